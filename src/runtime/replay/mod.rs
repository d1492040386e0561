//! Replay (docs/runtime.md, Replay): one stage of the firmware fed, through
//! its own code on a private bus, the inputs a flight recording says it
//! had, at the times it had them; what it publishes is compared byte for
//! byte with what it published when recorded, and the first difference is
//! reported with its time.
//!
//! A stage's outputs name the inputs they were made from (a path and a
//! plan event carry the `seq` of the cost map and the pose the planner
//! held; a cost map, its frame and the newest pose the updater had), so a
//! replay does not guess which of the recorded inputs had arrived when the
//! stage ran: it gives it those, and steps it at the output's own time.
//! The drivers are fed the device's bytes as recorded at the hal boundary,
//! each with its receive stamp, which is the time a driver takes.

mod control;
mod costmap;
mod drivers;
mod graph;
mod out;
mod planner;

pub use graph::{Drift, GraphReplayed};
use out::{Out, Replaying};
pub use out::{OutFile, REPLAY_METADATA, Written};

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use bytemuck::Pod;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{PlacementDefault, ZeroCopySend};
use serde::Serialize;

use crate::config::Config;
use crate::files::flight_log;
use crate::runtime::bus::{Domain, publish_in_place};
use crate::runtime::flight::RunInputs;
use crate::runtime::pipeline::Ipc;

/// The stages a recording can replay, in the firmware's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The Ouster's UDP datagrams in; LiDAR frames out (judged by the
    /// frames the cost maps name and the recorded point clouds).
    Lidar,
    /// The SBG's serial bytes in; poses out.
    Ins,
    /// LiDAR frames (the LiDAR driver replayed) and poses in; cost maps out.
    Costmap,
    /// Cost maps, poses and goals in; paths and plan events out.
    Planner,
    /// Its tick records, and the poses, paths, operator inputs and chassis
    /// frames they name, in; its decisions and the CAN frames it sends out.
    Control,
}

impl Stage {
    pub const ALL: [Self; 5] = [
        Self::Lidar,
        Self::Ins,
        Self::Costmap,
        Self::Planner,
        Self::Control,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Lidar => "lidar",
            Self::Ins => "ins",
            Self::Costmap => "costmap",
            Self::Planner => "planner",
            Self::Control => "control",
        }
    }
}

/// Where a replay first parted from the recording.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    /// Seconds after the stage's first recorded output.
    pub t_s: f64,
    /// The stage's time (ns, the firmware's clock: monotonic, or a
    /// lock-step run's simulated one).
    pub at_ns: u64,
    pub what: String,
}

/// What a replay found.
#[derive(Debug, Clone, Serialize)]
pub struct Replayed {
    pub stage: Stage,
    /// The configuration replayed under: "recorded" or the file given.
    pub config: String,
    /// Times the stage was stepped (datagrams or reads, for a driver).
    pub steps: u64,
    /// Recorded outputs compared, and how many were identical.
    pub outputs: u64,
    pub identical: u64,
    /// Outputs that differ, and outputs only one side published.
    pub differences: u64,
    pub first_difference: Option<Difference>,
    /// Recorded searches that ended at their time limit: the machine's
    /// speed decided them, and a replay (which has no time limit) may not
    /// repeat them.
    pub time_limited: u64,
    /// What the recording lacks that the replay would need (outputs or
    /// inputs the recorder dropped, a start mid-run), said once each.
    pub notes: Vec<String>,
    /// Where the recording ends early (a firmware killed), if it does.
    pub cut_short: Option<String>,
    /// The replay's recording (`--out`), if one was asked for.
    pub written: Option<Written>,
}

/// What a replay runs under.
#[derive(Debug, Clone)]
pub struct Under {
    pub config: Config,
    /// Which configuration it is, for the report: "recorded" or its file.
    pub config_name: String,
    /// The reward's θ for the cost-map updater: Some(None) the geometric
    /// cost, None the recorded one.
    pub theta: Option<Option<Vec<f64>>>,
    /// A new recording of the replay (`--out`), if asked for.
    pub out: Option<OutFile>,
}

/// Replay the whole graph of the recording `file` under `under`, from its
/// devices' records, in lock-step at the recorded ticks' times.
pub fn replay_graph(file: &Path, under: &Under) -> Result<GraphReplayed> {
    let map = flight_log::map(file)?;
    // What replays killed before their end left on the bus.
    Domain::remove_dead_private();
    refuse_part(file, &map, "whole graph")?;
    let mut inputs = recorded_inputs(&map, file)?;
    match &under.theta {
        Some(theta) => inputs.theta = theta.clone(),
        None if inputs.theta.is_some() => same_features(file, &under.config)?,
        None => {}
    }
    let out = match &under.out {
        Some(o) => Out::create(o, file, &map, Replaying::Graph, under)?,
        None => Out::default(),
    };
    let replayed = graph::replay(&map, &under.config, &inputs, &out);
    let written = out.finish(replayed.as_ref().ok().map(|r| r.cut_short.as_deref()));
    let mut report = replayed?;
    report.written = written?;
    report.config = under.config_name.clone();
    for s in &mut report.stages {
        s.config = under.config_name.clone();
    }
    Ok(report)
}

/// A rotated recording's later file starts mid-run: a replay of what needs
/// the stages' earlier state (`what`) is refused, saying how to join the
/// run.
fn refuse_part(file: &Path, map: &[u8], what: &str) -> Result<()> {
    // (Written at its head: a file that breaks later has it.)
    let Some(part) = flight_log::read_metadata(map, flight_log::PART_METADATA)
        .ok()
        .flatten()
    else {
        return Ok(());
    };
    let get = |k: &str| part.get(k).cloned().unwrap_or_else(|| "?".into());
    bail!(
        "{} is part {} of a rotated recording (it follows {}): it starts mid-run, and the \
         {what}'s state and counters before it are in the files before it. Join the run's files \
         from its first: `ridgeline log recover FIRST.mcap … {} --out run.mcap`, and replay that",
        file.display(),
        get("part"),
        get("follows"),
        file.display()
    )
}

/// Replay `stage` of the recording `file` under `under`.
pub fn replay(file: &Path, stage: Stage, under: &Under) -> Result<Replayed> {
    let map = flight_log::map(file)?;
    // What replays killed before their end left on the bus.
    Domain::remove_dead_private();
    if stage != Stage::Planner {
        refuse_part(file, &map, stage.name())?;
    }
    let out = match &under.out {
        Some(o) => Out::create(o, file, &map, Replaying::Stage(stage), under)?,
        None => Out::default(),
    };
    let replayed = (|| match stage {
        Stage::Planner => planner::replay(&map, &under.config, &out),
        Stage::Control => control::replay(&map, &under.config, &out),
        Stage::Lidar => drivers::replay_lidar(&map, &under.config, &recorded_inputs(&map, file)?),
        Stage::Ins => drivers::replay_ins(&map, &recorded_inputs(&map, file)?, &out),
        Stage::Costmap => {
            let mut inputs = recorded_inputs(&map, file)?;
            match &under.theta {
                Some(theta) => inputs.theta = theta.clone(),
                None if inputs.theta.is_some() => same_features(file, &under.config)?,
                None => {}
            }
            costmap::replay(&map, &under.config, &inputs, &out)
        }
    })();
    let written = out.finish(replayed.as_ref().ok().map(|r| r.cut_short.as_deref()));
    let mut report = replayed?;
    report.written = written?;
    report.config = under.config_name.clone();
    Ok(report)
}

/// The configuration a recording was made with.
pub fn recorded_config(file: &Path) -> Result<Config> {
    let map = flight_log::map(file)?;
    let meta = flight_log::read_metadata(&map, flight_log::CONFIG_METADATA)
        .with_context(|| {
            format!(
                "{}: its configuration cannot be read: give the run's with --config",
                file.display()
            )
        })?
        .with_context(|| {
            format!(
                "{} holds no configuration (recorded before this version, or not by ridgeline): \
                 give the run's with --config",
                file.display()
            )
        })?;
    let toml = meta.get("toml").with_context(|| {
        format!(
            "{}: its configuration record has no `toml` entry",
            file.display()
        )
    })?;
    Config::parse(
        toml,
        &format!("{} (its recorded configuration)", file.display()),
    )
    .map_err(|e| anyhow!("{e}"))
}

/// The recorded reward was learned on the recorded `[features]`: under
/// other ones its weights mean other states.
fn same_features(file: &Path, config: &Config) -> Result<()> {
    let recorded = recorded_config(file)?;
    if recorded.features != config.features {
        bail!(
            "the configuration given changes [features], on which the recorded reward was learned: give a reward learned on the new features with --reward FILE, or --geometric"
        );
    }
    Ok(())
}

/// What the firmware was given besides its configuration (the LiDAR's
/// metadata, the INS's datum, the reward), as the recording holds it.
fn recorded_inputs(map: &[u8], file: &Path) -> Result<RunInputs> {
    RunInputs::read(map)
        .with_context(|| format!("{}: its run inputs cannot be read", file.display()))?
        .with_context(|| {
            format!(
                "{} holds no {} record (recorded before this version): its drivers and \
                 cost-map updater cannot be replayed",
                file.display(),
                crate::runtime::flight::RUN_METADATA
            )
        })
}

/// Publish a recorded message (its used prefix; the rest zero).
fn publish_bytes<T>(publisher: &Publisher<Ipc, T, ()>, bytes: &[u8]) -> Result<()>
where
    T: Pod + ZeroCopySend + PlacementDefault + std::fmt::Debug + 'static,
{
    if bytes.len() > std::mem::size_of::<T>() {
        bail!(
            "a recorded message of {} bytes is larger than its type's {}",
            bytes.len(),
            std::mem::size_of::<T>()
        );
    }
    publish_in_place(publisher, |m: &mut T| {
        let all = bytemuck::bytes_of_mut(m);
        all[..bytes.len()].copy_from_slice(bytes);
        all[bytes.len()..].fill(0);
        Ok::<_, std::convert::Infallible>(())
    })?;
    Ok(())
}

/// A recorded message as its type, if its bytes are a prefix of it.
pub(crate) fn message<T: Pod>(bytes: &[u8]) -> Option<Box<T>> {
    if bytes.len() > std::mem::size_of::<T>() {
        return None;
    }
    let mut m: Box<T> = bytemuck::zeroed_box();
    bytemuck::bytes_of_mut(&mut *m)[..bytes.len()].copy_from_slice(bytes);
    Some(m)
}

/// Every message of a mapped recording, in file order, to `each`, until
/// the first error `each` returns (the replay's: returned) or the end;
/// returns where the file ends early, if it does ([`flight_log::cut_short`]).
/// Each message is copied to `out` (what it does not replace) before
/// `each` sees it.
fn read_each(
    file: &[u8],
    out: &Out,
    mut each: impl FnMut(&flight_log::ChannelMeta, &mcap::records::MessageHeader, &[u8]) -> Result<()>,
) -> Result<Option<String>> {
    let mut failure = None;
    let cut = flight_log::read_messages(file, |c, h, data| {
        if failure.is_none()
            && let Err(e) = out.copy(c, h, data).and_then(|()| each(c, h, data))
        {
            failure = Some(e);
        }
    });
    match failure {
        Some(e) => Err(e),
        None => Ok(flight_log::cut_short(file, cut)),
    }
}

/// Every channel of `expected` (topic, schema) that the recording holds
/// must be of this version's schema.
fn check_schemas(file: &[u8], expected: &[(&str, &str)]) -> Result<()> {
    let mut check = SchemaCheck::new(expected);
    let _ = flight_log::read_messages(file, |c, _, _| check.see(c));
    check.result()
}

/// [`check_schemas`] within a pass over the file that reads it anyway.
struct SchemaCheck<'a> {
    expected: &'a [(&'a str, &'a str)],
    wrong: Option<String>,
}

impl<'a> SchemaCheck<'a> {
    fn new(expected: &'a [(&'a str, &'a str)]) -> Self {
        Self {
            expected,
            wrong: None,
        }
    }

    /// A message of channel `c` read.
    fn see(&mut self, c: &flight_log::ChannelMeta) {
        if self.wrong.is_none()
            && let Some((_, want)) = self.expected.iter().find(|(t, _)| *t == c.topic)
            && c.schema != *want
        {
            self.wrong = Some(format!(
                "{} was recorded as {}; this version replays {want}",
                c.topic, c.schema
            ));
        }
    }

    fn result(self) -> Result<()> {
        match self.wrong {
            Some(w) => bail!("{w}: replay it with the version that recorded it"),
            None => Ok(()),
        }
    }
}

/// Notes kept (the rest counted in the last).
const MAX_NOTES: usize = 8;

/// The verdict under way: outputs compared, the first difference with its
/// time, notes.
struct Judge {
    report: Replayed,
    /// The stage's first recorded output's time: differences are said
    /// from it.
    first_ns: Option<u64>,
}

impl Judge {
    fn new(stage: Stage) -> Self {
        Self {
            report: Replayed {
                stage,
                config: String::new(),
                steps: 0,
                outputs: 0,
                identical: 0,
                differences: 0,
                first_difference: None,
                time_limited: 0,
                notes: Vec::new(),
                cut_short: None,
                written: None,
            },
            first_ns: None,
        }
    }

    /// A recorded output of time `at_ns` is judged.
    fn output(&mut self, at_ns: u64) {
        self.report.outputs += 1;
        self.first_ns.get_or_insert(at_ns);
    }

    fn same(&mut self) {
        self.report.identical += 1;
    }

    fn note(&mut self, text: String) {
        if self.report.notes.len() < MAX_NOTES {
            self.report.notes.push(text);
        } else if self.report.notes.len() == MAX_NOTES {
            self.report.notes.push("(more notes left out)".into());
        }
    }

    /// Recorded outputs at the end of a cut-short file whose inputs it
    /// lost, said.
    fn lost_at_end(&mut self, n: u64, what: &str) {
        if n > 0 {
            self.note(format!(
                "{n} recorded {what} at the end have lost their inputs with the file's end: not \
                 judged"
            ));
        }
    }

    fn differ(&mut self, at_ns: u64, what: String) {
        log::debug!("replay differs at {at_ns} ns: {what}");
        self.report.differences += 1;
        // The earliest (pairs may settle out of time order).
        if self
            .report
            .first_difference
            .as_ref()
            .is_none_or(|d| at_ns < d.at_ns)
        {
            let first = self.first_ns.unwrap_or(at_ns);
            self.report.first_difference = Some(Difference {
                t_s: at_ns.saturating_sub(first) as f64 * 1e-9,
                at_ns,
                what,
            });
        }
    }
}

/// A recorded and a replayed output of one key, or one side's alone.
#[derive(Debug, PartialEq)]
enum Paired<R, P> {
    Both(u64, R, P),
    /// The replay went past this key without making it.
    RecordedOnly(u64, R),
    /// The recording went past this key without holding it.
    ReplayedOnly(u64, P),
}

/// Recorded and replayed outputs of one kind, paired by a key that grows
/// on each side (a `seq`, a receive time) whatever order the recorder
/// wrote them in: a key one side has gone past and the other lacks is
/// that side's alone. What waits for its pair is bounded (`cap` each,
/// the oldest given up alone).
struct Pairs<R, P> {
    recorded: BTreeMap<u64, R>,
    replayed: BTreeMap<u64, P>,
    recorded_max: Option<u64>,
    replayed_max: Option<u64>,
    cap: usize,
}

impl<R, P> Pairs<R, P> {
    fn new(cap: usize) -> Self {
        Self {
            recorded: BTreeMap::new(),
            replayed: BTreeMap::new(),
            recorded_max: None,
            replayed_max: None,
            cap: cap.max(1),
        }
    }

    fn recorded(&mut self, key: u64, r: R, out: &mut impl FnMut(Paired<R, P>)) {
        self.recorded_max = Some(self.recorded_max.map_or(key, |m| m.max(key)));
        while let Some(e) = self.replayed.first_entry()
            && *e.key() < key
        {
            let (k, p) = e.remove_entry();
            out(Paired::ReplayedOnly(k, p));
        }
        if let Some(p) = self.replayed.remove(&key) {
            out(Paired::Both(key, r, p));
        } else if self.replayed_max.is_some_and(|m| m > key) {
            out(Paired::RecordedOnly(key, r));
        } else {
            self.recorded.insert(key, r);
            if self.recorded.len() > self.cap
                && let Some((k, r)) = self.recorded.pop_first()
            {
                out(Paired::RecordedOnly(k, r));
            }
        }
    }

    fn replayed(&mut self, key: u64, p: P, out: &mut impl FnMut(Paired<R, P>)) {
        self.replayed_max = Some(self.replayed_max.map_or(key, |m| m.max(key)));
        while let Some(e) = self.recorded.first_entry()
            && *e.key() < key
        {
            let (k, r) = e.remove_entry();
            out(Paired::RecordedOnly(k, r));
        }
        if let Some(r) = self.recorded.remove(&key) {
            out(Paired::Both(key, r, p));
        } else if self.recorded_max.is_some_and(|m| m > key) {
            out(Paired::ReplayedOnly(key, p));
        } else {
            self.replayed.insert(key, p);
            if self.replayed.len() > self.cap
                && let Some((k, p)) = self.replayed.pop_first()
            {
                out(Paired::ReplayedOnly(k, p));
            }
        }
    }

    /// What is left unpaired at the end, in key order. In a file `cut`
    /// short, the recorded outputs past the replay's last have lost their
    /// inputs with the file's end: they are not judged, only counted
    /// (returned).
    fn finish(&mut self, cut: bool, out: &mut impl FnMut(Paired<R, P>)) -> u64 {
        let mut lost = 0;
        if cut {
            let past = self.replayed_max.map_or(0, |m| m.saturating_add(1));
            lost = self.recorded.split_off(&past).len() as u64;
        }
        let recorded = std::mem::take(&mut self.recorded).into_iter();
        let replayed = std::mem::take(&mut self.replayed).into_iter();
        let mut left: Vec<Paired<R, P>> = recorded
            .map(|(k, r)| Paired::RecordedOnly(k, r))
            .chain(replayed.map(|(k, p)| Paired::ReplayedOnly(k, p)))
            .collect();
        left.sort_by_key(|p| match p {
            Paired::Both(k, ..) | Paired::RecordedOnly(k, _) | Paired::ReplayedOnly(k, _) => *k,
        });
        left.into_iter().for_each(out);
        lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(events: &[(bool, u64)]) -> Vec<Paired<u64, u64>> {
        let mut pairs = Pairs::new(4);
        let mut got = Vec::new();
        let mut out = |p| got.push(p);
        for &(recorded, k) in events {
            if recorded {
                pairs.recorded(k, k * 10, &mut out);
            } else {
                pairs.replayed(k, k * 100, &mut out);
            }
        }
        pairs.finish(false, &mut out);
        got
    }

    #[test]
    fn pairs_match_by_key_whatever_side_comes_first() {
        use Paired::*;
        // 1 recorded first, 2 replayed first; 3 only replayed (the recorder
        // dropped it); 5 only recorded (the replay skipped it).
        let got = run(&[
            (true, 1),
            (false, 1),
            (false, 2),
            (true, 2),
            (false, 3),
            (false, 4),
            (true, 4),
            (true, 5),
            (false, 6),
            (true, 6),
        ]);
        assert_eq!(
            got,
            vec![
                Both(1, 10, 100),
                Both(2, 20, 200),
                ReplayedOnly(3, 300),
                Both(4, 40, 400),
                RecordedOnly(5, 50),
                Both(6, 60, 600),
            ]
        );
    }

    #[test]
    fn a_cut_short_file_leaves_its_last_outputs_unjudged() {
        let mut pairs: Pairs<u64, u64> = Pairs::new(8);
        let mut got = Vec::new();
        let mut out = |p| got.push(p);
        pairs.replayed(1, 100, &mut out);
        pairs.recorded(1, 10, &mut out);
        pairs.recorded(2, 20, &mut out);
        pairs.recorded(3, 30, &mut out);
        assert_eq!(pairs.finish(true, &mut out), 2);
        assert_eq!(got, vec![Paired::Both(1, 10, 100)]);
    }

    #[test]
    fn what_waits_is_bounded_and_what_is_left_comes_out_at_the_end() {
        use Paired::*;
        let mut events: Vec<(bool, u64)> = (1..=6).map(|k| (true, k)).collect();
        events.push((false, 7));
        let got = run(&events);
        // Four wait; 1 and 2 are given up as the fifth and sixth come; the
        // replay's 7 passes the rest.
        assert_eq!(
            got,
            vec![
                RecordedOnly(1, 10),
                RecordedOnly(2, 20),
                RecordedOnly(3, 30),
                RecordedOnly(4, 40),
                RecordedOnly(5, 50),
                RecordedOnly(6, 60),
                ReplayedOnly(7, 700),
            ]
        );
    }
}
