//! The values an argument takes that clap does not know: poses, an
//! origin, a scenario's name (the library's types know nothing of clap).

use crate::domain::ScenarioName;
use crate::plan::Pose;

/// `--name A`, `--scenario b`: a scenario by its letter, either case.
impl clap::ValueEnum for ScenarioName {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        let (name, alias) = match self {
            ScenarioName::A => ("A", "a"),
            ScenarioName::B => ("B", "b"),
            ScenarioName::C => ("C", "c"),
        };
        Some(clap::builder::PossibleValue::new(name).alias(alias))
    }
}

/// An origin `x,y` (m), as `--origin` takes it.
pub fn parse_origin(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let parse = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
    match parts.as_slice() {
        [x, y] => match (parse(x), parse(y)) {
            (Some(x), Some(y)) => Ok([x, y]),
            _ => Err(format!("'{text}' is not two finite numbers x,y (m)")),
        },
        _ => Err(format!(
            "'{text}' is not of the form x,y (m), for example --origin=-10,-10"
        )),
    }
}

/// The largest yaw taken (rad, either sign: two turns); beyond it a yaw
/// is a mistake, most likely degrees without their `deg`.
const MAX_YAW_RAD: f64 = 4.0 * std::f64::consts::PI;

/// A pose `x,y,yaw` (m, m, and the yaw in radians or, suffixed `deg`,
/// degrees), as every command takes one: `--start`, `--goal`, `goal`.
pub fn parse_pose_xyz(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let number = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
    let yaw = |s: &str| match s.strip_suffix("deg") {
        Some(d) => number(d.trim()).map(f64::to_radians),
        None => number(s),
    };
    match parts.as_slice() {
        [x, y, a] => match (number(x), number(y), yaw(a)) {
            (Some(_), Some(_), Some(rad)) if rad.abs() > MAX_YAW_RAD => Err(format!(
                "'{text}': the yaw {a} is more than two turns (±{MAX_YAW_RAD:.4} rad); \
                 give radians, or degrees as e.g. 90deg"
            )),
            (Some(x), Some(y), Some(a)) => Ok([x, y, a]),
            _ => Err(format!(
                "'{text}' is not three finite numbers x,y,yaw (m, m, rad or e.g. 90deg)"
            )),
        },
        _ => Err(format!(
            "'{text}' is not of the form x,y,yaw (m, m, rad), for example --start=2,10,0 or --goal=18,10,90deg"
        )),
    }
}

/// [`parse_pose_xyz`] as a planner's [`Pose`].
pub fn parse_pose(text: &str) -> Result<Pose, String> {
    parse_pose_xyz(text).map(|[x, y, yaw]| Pose::new(x, y, yaw))
}
