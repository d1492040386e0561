//! Replay (docs/runtime.md, Replay): one stage of the firmware fed, through
//! its own code on a private bus, the inputs a flight recording says it
//! had, at the times it had them; what it publishes is compared byte for
//! byte with what it published when recorded, and the first difference is
//! reported with its time.
//!
//! A stage's outputs name the inputs they were made from (a path and a
//! plan event carry the `seq` of the cost map and the pose the planner
//! held), so a replay does not guess which of the recorded inputs had
//! arrived when the stage ran: it gives it those, and steps it at the
//! output's own time.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use bytemuck::Pod;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{PlacementDefault, ZeroCopySend};
use serde::Serialize;

use crate::config::Config;
use crate::files::flight_log;
use crate::plan::replan::Trigger;
use crate::runtime::bus::{self, Domain, publish_in_place, topic};
use crate::runtime::flight::{Recorded, bus_channel};
use crate::runtime::messages::{self, CostMap, Goal, PlanEvent};
use crate::runtime::pipeline::{Health, Ipc, PlannerStage, SimClock};

/// The stages a recording can replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Cost maps, poses and goals in; paths and plan events out.
    Planner,
}

impl Stage {
    pub const ALL: [Self; 1] = [Self::Planner];

    pub fn name(self) -> &'static str {
        match self {
            Self::Planner => "planner",
        }
    }
}

/// Where a replay first parted from the recording.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    /// Seconds after the recording's first message.
    pub t_s: f64,
    /// The stage's time (ns, the firmware's monotonic clock).
    pub at_ns: u64,
    pub what: String,
}

/// What a replay found.
#[derive(Debug, Clone, Serialize)]
pub struct Replayed {
    pub stage: Stage,
    /// The configuration replayed under: "recorded" or the file given.
    pub config: String,
    /// Times the stage was stepped.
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
    /// Where the recording ends early (a firmware killed), if it does.
    pub cut_short: Option<String>,
}

impl Replayed {
    pub fn identical(&self) -> bool {
        self.differences == 0 && self.outputs > 0
    }
}

/// Replay `stage` of the recording `file` under `config` (`config_name`
/// says which it is, for the report).
pub fn replay(file: &Path, stage: Stage, config: &Config, config_name: &str) -> Result<Replayed> {
    let map = flight_log::map(file)?;
    match stage {
        Stage::Planner => replay_planner(&map, config, config_name),
    }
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

/// A private bus for one replay, removed when dropped.
fn private_domain() -> Domain {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    Domain {
        prefix: format!(
            "rlreplay{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ),
        root_path: None,
    }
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
fn message<T: Pod>(bytes: &[u8]) -> Option<Box<T>> {
    if bytes.len() > std::mem::size_of::<T>() {
        return None;
    }
    let mut m: Box<T> = bytemuck::zeroed_box();
    bytemuck::bytes_of_mut(&mut *m)[..bytes.len()].copy_from_slice(bytes);
    Some(m)
}

/// The planner's outputs of one step, as bytes a replay compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    Path,
    Event,
}

impl Output {
    fn name(self) -> &'static str {
        match self {
            Self::Path => "path",
            Self::Event => "plan event",
        }
    }
}

/// Cost maps kept for the outputs that name them (a path names the
/// newest the planner had; the recorder may have taken a few newer before
/// it took the path).
const KEPT_COSTMAPS: usize = 16;
/// Poses kept likewise (100 Hz: five seconds).
const KEPT_POSES: usize = 512;
/// Goals a recording may hold (operator inputs: a bound on its memory).
const MAX_GOALS: usize = 1 << 16;

fn replay_planner(file: &[u8], config: &Config, config_name: &str) -> Result<Replayed> {
    let costmap_ch = bus_channel(topic::COSTMAP);
    let pose_ch = bus_channel(topic::POSE);
    let goal_ch = bus_channel(topic::GOAL);
    let path_ch = bus_channel(topic::PATH);
    let event_ch = bus_channel(topic::PLAN_EVENT);
    // The goals first (the recorder may take a goal after the plan it
    // started: its topics are taken in turn).
    let mut goals: Vec<(u64, Vec<u8>)> = Vec::new();
    let mut first_ns = None;
    let mut too_many = false;
    let stopped = flight_log::read_messages(file, |c, h, data| {
        first_ns.get_or_insert(h.log_time);
        if c.topic == goal_ch {
            if goals.len() >= MAX_GOALS {
                too_many = true;
            } else if let Some(g) = message::<Goal>(data) {
                goals.push((g.seq, data.to_vec()));
            }
        }
    });
    if too_many {
        bail!("the recording holds more than {MAX_GOALS} goals: not replayed");
    }
    // (Where it stops, the second reading says.)
    drop(stopped);
    let first_ns = first_ns.context("the recording holds no messages")?;
    let mut r = Replayer::new(config, goals)?;
    let mut failure = None;
    let mut seen_outputs = false;
    let cut = flight_log::read_messages(file, |c, _, data| {
        if failure.is_some() {
            return;
        }
        let step = if c.topic == costmap_ch {
            if let Some(m) = message::<CostMap>(data) {
                keep(&mut r.costmaps, KEPT_COSTMAPS, m.seq, data);
            }
            None
        } else if c.topic == pose_ch {
            if let Some(m) = message::<messages::Pose>(data) {
                keep(&mut r.poses, KEPT_POSES, m.seq, data);
            }
            None
        } else if c.topic == path_ch {
            message::<messages::Path>(data).map(|m| {
                let inputs = Inputs {
                    at_ns: m.stamp_ns,
                    costmap_seq: m.costmap_seq,
                    pose_seq: m.pose_seq,
                    goal_seq: m.goal_seq,
                };
                (Output::Path, inputs, data.to_vec())
            })
        } else if c.topic == event_ch {
            message::<PlanEvent>(data).map(|m| {
                let inputs = Inputs {
                    at_ns: m.at_ns,
                    costmap_seq: m.costmap_seq,
                    pose_seq: m.pose_seq,
                    goal_seq: m.goal_seq,
                };
                if m.time_limited == 1 {
                    r.report.time_limited += 1;
                }
                let bytes = bytemuck::bytes_of(&m.replayable()).to_vec();
                (Output::Event, inputs, bytes)
            })
        } else {
            None
        };
        if let Some((kind, inputs, bytes)) = step {
            seen_outputs = true;
            if let Err(e) = r.compare(kind, inputs, &bytes, first_ns) {
                failure = Some(e);
            }
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    if !seen_outputs {
        bail!(
            "the recording holds no {} or {}: nothing of the planner to replay (was it recorded \
             before this version?)",
            path_ch,
            event_ch
        );
    }
    r.finish_step(first_ns)?;
    let mut report = r.report;
    report.config = config_name.to_string();
    report.cut_short = cut;
    Ok(report)
}

/// Keep the message `seq` (bytes), the newest `n`.
fn keep(kept: &mut VecDeque<(u64, Vec<u8>)>, n: usize, seq: u64, bytes: &[u8]) {
    if kept.len() == n {
        kept.pop_front();
    }
    kept.push_back((seq, bytes.to_vec()));
}

/// What one recorded output says the stage had when it made it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Inputs {
    at_ns: u64,
    costmap_seq: u64,
    pose_seq: u64,
    goal_seq: u64,
}

/// The planner on a private bus, with the inputs it is given and what it
/// published at the current step.
struct Replayer {
    // Field order is drop order: the stage and ports before the domain.
    planner: PlannerStage,
    costmap_pub: Publisher<Ipc, CostMap, ()>,
    pose_pub: Publisher<Ipc, messages::Pose, ()>,
    goal_pub: Publisher<Ipc, Goal, ()>,
    paths: Subscriber<Ipc, messages::Path, ()>,
    events: Subscriber<Ipc, PlanEvent, ()>,
    _node: iceoryx2::node::Node<Ipc>,
    clock: SimClock,
    costmaps: VecDeque<(u64, Vec<u8>)>,
    poses: VecDeque<(u64, Vec<u8>)>,
    goals: Vec<(u64, Vec<u8>)>,
    goals_given: usize,
    given: Option<Inputs>,
    /// The replayed outputs of the current step not yet compared.
    pending: VecDeque<(Output, Vec<u8>)>,
    /// Why the current step's inputs are not what the stage had.
    missing: Option<String>,
    report: Replayed,
}

impl Replayer {
    fn new(config: &Config, goals: Vec<(u64, Vec<u8>)>) -> Result<Self> {
        let domain = private_domain();
        // No time limit: a search ends at its node limit, as in lock-step.
        let search_clock = Box::new(ridgeline_hal::ManualClock::new(Duration::ZERO));
        let planner = PlannerStage::new(&domain, config, search_clock, Arc::new(Health::default()))
            .context("the planner to replay")?;
        let (node, _) = bus::node::<Ipc>("replay", &domain)?;
        Ok(Self {
            planner,
            costmap_pub: bus::publisher(&node, topic::COSTMAP)?,
            pose_pub: bus::publisher(&node, topic::POSE)?,
            goal_pub: bus::publisher(&node, topic::GOAL)?,
            paths: bus::subscriber(&node, topic::PATH)?,
            events: bus::subscriber(&node, topic::PLAN_EVENT)?,
            _node: node,
            clock: SimClock::default(),
            costmaps: VecDeque::with_capacity(KEPT_COSTMAPS),
            poses: VecDeque::with_capacity(KEPT_POSES),
            goals,
            goals_given: 0,
            given: None,
            pending: VecDeque::new(),
            missing: None,
            report: Replayed {
                stage: Stage::Planner,
                config: String::new(),
                steps: 0,
                outputs: 0,
                identical: 0,
                differences: 0,
                first_difference: None,
                time_limited: 0,
                cut_short: None,
            },
        })
    }

    fn differ(&mut self, at_ns: u64, first_ns: u64, what: String) {
        self.report.differences += 1;
        if self.report.first_difference.is_none() {
            let what = match &self.missing {
                Some(m) => format!("{what} ({m})"),
                None => what,
            };
            self.report.first_difference = Some(Difference {
                t_s: at_ns.saturating_sub(first_ns) as f64 * 1e-9,
                at_ns,
                what,
            });
        }
    }

    /// The replayed outputs of the step that ended and were not recorded.
    fn finish_step(&mut self, first_ns: u64) -> Result<()> {
        self.drain()?;
        let at = self.given.map_or(0, |g| g.at_ns);
        while let Some((kind, bytes)) = self.pending.pop_front() {
            let what = match kind {
                Output::Event => describe_event(message::<PlanEvent>(&bytes).as_deref()),
                Output::Path => describe_path(message::<messages::Path>(&bytes).as_deref()),
            };
            self.differ(
                at,
                first_ns,
                format!(
                    "the replay published a {} the recording lacks: {what}",
                    kind.name()
                ),
            );
        }
        Ok(())
    }

    fn drain(&mut self) -> Result<()> {
        while let Some(s) = self
            .events
            .receive()
            .map_err(|e| anyhow!("the replay cannot receive plan events: {e:?}"))?
        {
            let bytes = bytemuck::bytes_of(&s.payload().replayable()).to_vec();
            self.pending.push_back((Output::Event, bytes));
        }
        while let Some(s) = self
            .paths
            .receive()
            .map_err(|e| anyhow!("the replay cannot receive paths: {e:?}"))?
        {
            self.pending
                .push_back((Output::Path, s.payload().used().to_vec()));
        }
        Ok(())
    }

    /// Step the planner with what `inputs` names, at its time.
    fn step(&mut self, inputs: Inputs, first_ns: u64) -> Result<()> {
        self.finish_step(first_ns)?;
        self.missing = None;
        let last = self.given;
        while self.goals_given < self.goals.len()
            && self.goals[self.goals_given].0 <= inputs.goal_seq
        {
            publish_bytes(&self.goal_pub, &self.goals[self.goals_given].1)?;
            self.goals_given += 1;
        }
        if last.is_none_or(|l| l.costmap_seq != inputs.costmap_seq) && inputs.costmap_seq > 0 {
            match self.costmaps.iter().find(|(s, _)| *s == inputs.costmap_seq) {
                Some((_, bytes)) => publish_bytes(&self.costmap_pub, bytes)?,
                None => {
                    self.missing = Some(format!(
                        "cost map {} is not in the recording: the recorder dropped it",
                        inputs.costmap_seq
                    ))
                }
            }
        }
        if last.is_none_or(|l| l.pose_seq != inputs.pose_seq) && inputs.pose_seq > 0 {
            match self.poses.iter().find(|(s, _)| *s == inputs.pose_seq) {
                Some((_, bytes)) => publish_bytes(&self.pose_pub, bytes)?,
                None => {
                    self.missing = Some(format!(
                        "pose {} is not in the recording: the recorder dropped it",
                        inputs.pose_seq
                    ))
                }
            }
        }
        self.clock.set(inputs.at_ns);
        self.planner.poll(&self.clock)?;
        self.given = Some(inputs);
        self.report.steps += 1;
        self.drain()
    }

    /// One recorded output: step the planner if it is a new step's, then
    /// compare it with the replay's output of its kind.
    fn compare(
        &mut self,
        kind: Output,
        inputs: Inputs,
        recorded: &[u8],
        first_ns: u64,
    ) -> Result<()> {
        if self.given.is_none_or(|g| g.at_ns != inputs.at_ns) {
            self.step(inputs, first_ns)?;
        }
        self.report.outputs += 1;
        let at = inputs.at_ns;
        let Some(i) = self.pending.iter().position(|(k, _)| *k == kind) else {
            let what = match kind {
                Output::Event => describe_event(message::<PlanEvent>(recorded).as_deref()),
                Output::Path => describe_path(message::<messages::Path>(recorded).as_deref()),
            };
            self.differ(
                at,
                first_ns,
                format!(
                    "the replay published no {} where the recording has {what}",
                    kind.name()
                ),
            );
            return Ok(());
        };
        let (_, replayed) = self.pending.remove(i).expect("found");
        if replayed == recorded {
            self.report.identical += 1;
            return Ok(());
        }
        let what = match kind {
            Output::Event => {
                let (a, b) = (
                    message::<PlanEvent>(recorded),
                    message::<PlanEvent>(&replayed),
                );
                format!(
                    "plan event: recorded {}, replayed {}",
                    describe_event(a.as_deref()),
                    describe_event(b.as_deref())
                )
            }
            Output::Path => {
                let (a, b) = (
                    message::<messages::Path>(recorded),
                    message::<messages::Path>(&replayed),
                );
                path_difference(a.as_deref(), b.as_deref())
            }
        };
        self.differ(at, first_ns, what);
        Ok(())
    }
}

fn describe_event(e: Option<&PlanEvent>) -> String {
    let Some(e) = e else {
        return "an unreadable plan event".into();
    };
    let trigger = Trigger::from_code(e.trigger).map_or("?".to_string(), |t| format!("{t:?}"));
    let error = messages::text_of(&e.error);
    format!(
        "plan {} ({trigger}) to ({:.2}, {:.2}, {:.2}){}{}",
        e.seq,
        e.target[0],
        e.target[1],
        e.target[2],
        if e.adopted == 1 {
            ", adopted"
        } else {
            ", not adopted"
        },
        if error.is_empty() {
            String::new()
        } else {
            format!(": {error}")
        }
    )
}

fn describe_path(p: Option<&messages::Path>) -> String {
    match p {
        Some(p) => format!("path {} of {} poses", p.plan_id, p.len),
        None => "an unreadable path".into(),
    }
}

/// How two paths differ: their identity, their length, or the first pose.
fn path_difference(recorded: Option<&messages::Path>, replayed: Option<&messages::Path>) -> String {
    let (Some(a), Some(b)) = (recorded, replayed) else {
        return format!(
            "path: recorded {}, replayed {}",
            describe_path(recorded),
            describe_path(replayed)
        );
    };
    if (a.plan_id, a.goal_seq, a.len) != (b.plan_id, b.goal_seq, b.len) {
        return format!(
            "path: recorded {} (goal {}), replayed {} (goal {})",
            describe_path(Some(a)),
            a.goal_seq,
            describe_path(Some(b)),
            b.goal_seq
        );
    }
    match a.poses().iter().zip(b.poses()).position(|(p, q)| p != q) {
        Some(i) => {
            let (p, q) = (a.poses()[i], b.poses()[i]);
            format!(
                "path {}: pose {i} recorded ({:.4}, {:.4}, {:.4}) cost {}, replayed ({:.4}, {:.4}, {:.4}) cost {}",
                a.plan_id, p.x, p.y, p.yaw, p.cost, q.x, q.y, q.yaw, q.cost
            )
        }
        None => format!("path {}: its header differs", a.plan_id),
    }
}
