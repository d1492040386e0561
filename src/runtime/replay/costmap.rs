//! The cost-map updater's replay: at each recorded cost map, the updater
//! is given the poses up to the one the map names and the frame it names
//! (rebuilt by the LiDAR driver from the recorded datagrams), stepped at
//! the map's time, and its map compared with the recorded one.

use std::collections::VecDeque;

use anyhow::{Context, Result, anyhow};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use ridgeline_hal::ouster::Frame;

use super::drivers::{LidarReplay, lidar_metadata};
use super::{Judge, Stage, check_schemas, message, publish_bytes, read_each};
use crate::config::Config;
use crate::runtime::bus::{self, Domain, PrivateFiles, publish_in_place, topic};
use crate::runtime::flight::{Recorded, RunInputs, bus_channel};
use crate::runtime::messages::{self, CostMap, LidarFrame, Pose};
use crate::runtime::pipeline::{CostmapUpdater, Ipc, SimClock};
use crate::runtime::stages::{Given, Graph};

/// Frames the LiDAR driver rebuilt, kept for the cost maps that name them
/// (the recorder writes a map within milliseconds of its frame's last
/// datagram; a frame mapped is the newest then).
const KEPT_FRAMES: usize = 8;
/// Recorded poses kept (100 Hz: eighty seconds).
const KEPT_POSES: usize = 8192;
/// Recorded cost maps waiting for their frame or poses.
const WAITING_MAPS: usize = 64;
/// Poses given between the updater's looks: fewer than its subscriber
/// keeps (64), so none is lost that it had.
const POSES_PER_LOOK: usize = 32;

/// A recorded cost map: what it names, and its bytes.
struct RecordedMap {
    seq: u64,
    frame_seq: u64,
    frame_received_ns: u64,
    pose_seq: u64,
    published_ns: u64,
    bytes: Vec<u8>,
}

/// A frame the LiDAR driver rebuilt.
struct Rebuilt {
    seq: u64,
    received_ns: u64,
    frame: Frame,
}

struct Replayer {
    // Field order is drop order: the stage and ports, then the bus.
    updater: CostmapUpdater,
    frame_pub: Publisher<Ipc, LidarFrame, ()>,
    pose_pub: Publisher<Ipc, Pose, ()>,
    maps: Subscriber<Ipc, CostMap, ()>,
    _node: iceoryx2::node::Node<Ipc>,
    _bus: PrivateFiles,
    clock: SimClock,
    frames: VecDeque<Rebuilt>,
    newest_frame: u64,
    poses: VecDeque<(u64, Vec<u8>)>,
    newest_pose: u64,
    pose_given: u64,
    waiting: VecDeque<RecordedMap>,
    last_map: Option<u64>,
    /// The file is cut short: maps at its end whose frame it lost are
    /// counted in `lost`, not judged.
    cut_short: bool,
    lost: u64,
    judge: Judge,
    out: super::Out,
}

pub(super) fn replay(
    file: &[u8],
    config: &Config,
    inputs: &RunInputs,
    out: &super::Out,
) -> Result<super::Replayed> {
    let costmap_ch = bus_channel(topic::COSTMAP);
    let pose_ch = bus_channel(topic::POSE);
    check_schemas(
        file,
        &[
            (&costmap_ch, messages::type_name::<CostMap>()),
            (&pose_ch, messages::type_name::<Pose>()),
        ],
    )?;
    let mut lidar = LidarReplay::new(file, inputs)?;
    let meta = lidar_metadata(inputs)?;
    let bus = PrivateFiles::new(&Domain::private("replay"));
    let domain = bus.domain().clone();
    let updater = Graph::new(
        &domain,
        config,
        Given {
            theta: inputs.theta.clone(),
            lidar: Some(&meta),
            ins_datum: None,
        },
    )
    .updater()
    .context("the cost-map updater to replay")?;
    let (node, _) = bus::node::<Ipc>("replay", &domain)?;
    let mut r = Replayer {
        updater,
        frame_pub: bus::publisher(&node, topic::LIDAR)?,
        pose_pub: bus::publisher(&node, topic::POSE)?,
        maps: bus::subscriber(&node, topic::COSTMAP)?,
        _node: node,
        _bus: bus,
        clock: SimClock::default(),
        frames: (0..KEPT_FRAMES)
            .map(|_| Rebuilt {
                seq: 0,
                received_ns: 0,
                frame: Frame::new(meta.pixels_per_column, meta.columns_per_frame),
            })
            .collect(),
        newest_frame: 0,
        poses: VecDeque::with_capacity(KEPT_POSES),
        newest_pose: 0,
        pose_given: 0,
        waiting: VecDeque::new(),
        last_map: None,
        cut_short: false,
        lost: 0,
        judge: Judge::new(Stage::Costmap),
        out: out.clone(),
    };
    let cut = read_each(file, out, |c, h, data| {
        if LidarReplay::is_input(&c.topic) {
            let (frames, newest) = (&mut r.frames, &mut r.newest_frame);
            lidar
                .give(data, h.log_time, |f| {
                    // The oldest kept frame's buffers take the new one.
                    let mut slot = frames.pop_front().expect("KEPT_FRAMES > 0");
                    f.to_frame(&mut slot.frame)
                        .map_err(|e| anyhow!("a rebuilt LiDAR frame: {e}"))?;
                    (slot.seq, slot.received_ns) = (f.seq, f.received_ns);
                    *newest = f.seq;
                    frames.push_back(slot);
                    Ok(())
                })
                .and_then(|()| r.settle(false))
        } else if c.topic == pose_ch
            && let Some(p) = message::<Pose>(data)
        {
            if r.poses.len() == KEPT_POSES {
                r.poses.pop_front();
            }
            r.poses.push_back((p.seq, data.to_vec()));
            r.newest_pose = r.newest_pose.max(p.seq);
            r.settle(false)
        } else if c.topic == costmap_ch
            && let Some(m) = message::<CostMap>(data)
        {
            r.waiting.push_back(RecordedMap {
                seq: m.seq,
                frame_seq: m.frame_seq,
                frame_received_ns: m.frame_received_ns,
                pose_seq: m.pose_seq,
                published_ns: m.published_ns,
                bytes: data.to_vec(),
            });
            r.settle(false)
        } else {
            Ok(())
        }
    })?;
    r.cut_short = cut.is_some();
    r.settle(true)?;
    r.judge.lost_at_end(r.lost, "cost maps");
    if r.judge.report.outputs == 0 {
        r.judge
            .note("the recording holds no cost map: nothing of the updater to judge".into());
    }
    r.judge.report.cut_short = cut;
    Ok(r.judge.report)
}

impl Replayer {
    /// Step the updater at every waiting map whose frame and poses have
    /// come (all of them at the `end`, or when too many wait).
    fn settle(&mut self, end: bool) -> Result<()> {
        while let Some(m) = self.waiting.front() {
            let ready = m.frame_seq <= self.newest_frame && m.pose_seq <= self.newest_pose;
            if !(ready || end || self.waiting.len() > WAITING_MAPS) {
                break;
            }
            let m = self.waiting.pop_front().expect("front");
            self.step(m)?;
        }
        Ok(())
    }

    /// Give the updater what the recorded map `m` names, step it at the
    /// map's time, and compare.
    fn step(&mut self, m: RecordedMap) -> Result<()> {
        let at = m.published_ns;
        if self.cut_short && m.frame_seq > self.newest_frame {
            self.lost += 1;
            return Ok(());
        }
        self.judge.output(at);
        self.judge.report.steps += 1;
        match self.last_map {
            None if m.seq != 1 => self.judge.note(format!(
                "the recording starts mid-run, at cost map {}: the updater's map before it is not \
                 in the file, and a replay starts from an empty one",
                m.seq
            )),
            Some(last) if m.seq > last.saturating_add(1) => self.judge.note(format!(
                "cost maps {}..{} are not in the recording (the recorder dropped them): their \
                 frames are not in the replay's map",
                last + 1,
                m.seq - 1
            )),
            _ => {}
        }
        self.last_map = Some(m.seq);
        self.give_poses(m.pose_seq)?;
        let Some(f) = self.frames.iter().find(|f| f.seq == m.frame_seq) else {
            self.judge.differ(
                at,
                format!(
                    "cost map {}: its frame {} is not one the LiDAR driver rebuilt from the \
                     recorded datagrams (`replay --stage lidar` says why)",
                    m.seq, m.frame_seq
                ),
            );
            return Ok(());
        };
        if f.received_ns != m.frame_received_ns {
            self.judge.note(format!(
                "frame {} was rebuilt as received at {} ns, cost map {} names {} ns \
                 (`replay --stage lidar` says why)",
                f.seq, f.received_ns, m.seq, m.frame_received_ns
            ));
        }
        publish_in_place(&self.frame_pub, |out: &mut LidarFrame| {
            out.fill(&f.frame, f.seq, f.received_ns)
        })?;
        self.clock.set(at);
        self.updater.poll(&self.clock)?;
        let mut made = None;
        while let Some(s) = self
            .maps
            .receive()
            .map_err(|e| anyhow!("the replay cannot receive cost maps: {e:?}"))?
        {
            self.out.bus(topic::COSTMAP, s.payload())?;
            made = Some(s.payload().used().to_vec());
        }
        match made {
            Some(b) if b == m.bytes => self.judge.same(),
            Some(b) => {
                let what = map_difference(&m.bytes, &b);
                self.judge.differ(at, what);
            }
            None => self.judge.differ(
                at,
                format!(
                    "the updater made no cost map where the recording has cost map {}",
                    m.seq
                ),
            ),
        }
        Ok(())
    }

    /// The recorded poses after the last given, up to `upto`, in order,
    /// the updater looking between every few.
    fn give_poses(&mut self, upto: u64) -> Result<()> {
        if upto <= self.pose_given {
            return Ok(());
        }
        let mut expected = self.pose_given.saturating_add(1);
        let mut given = 0;
        let mut lacking = 0u64;
        let from = self.poses.partition_point(|(s, _)| *s <= self.pose_given);
        for (seq, bytes) in self.poses.range(from..) {
            if *seq > upto {
                break;
            }
            lacking += seq.saturating_sub(expected);
            expected = seq.saturating_add(1);
            publish_bytes(&self.pose_pub, bytes)?;
            given += 1;
            if given % POSES_PER_LOOK == 0 {
                self.updater.poll(&self.clock)?;
            }
        }
        lacking += upto.saturating_add(1).saturating_sub(expected);
        if lacking > 0 {
            self.judge.note(format!(
                "{lacking} poses up to pose {upto} are not in the recording (the recorder \
                 dropped them, or the file starts after them)"
            ));
        }
        self.pose_given = upto;
        Ok(())
    }
}

/// How two cost maps differ: what they name, their grid, or their cells.
fn map_difference(recorded: &[u8], replayed: &[u8]) -> String {
    let (Some(a), Some(b)) = (message::<CostMap>(recorded), message::<CostMap>(replayed)) else {
        return "a cost map: unreadable".into();
    };
    let names = |m: &CostMap| (m.seq, m.frame_seq, m.pose_seq, m.published_ns);
    if names(&a) != names(&b) {
        return format!(
            "cost map {}: recorded (seq, frame, pose, published ns) {:?}, replayed {:?}",
            a.seq,
            names(&a),
            names(&b)
        );
    }
    if (a.rows, a.cols, a.resolution_m, a.origin_m) != (b.rows, b.cols, b.resolution_m, b.origin_m)
    {
        return format!(
            "cost map {}: recorded a {} × {} grid at ({:.2}, {:.2}), replayed {} × {} at ({:.2}, \
             {:.2})",
            a.seq,
            a.rows,
            a.cols,
            a.origin_m[0],
            a.origin_m[1],
            b.rows,
            b.cols,
            b.origin_m[0],
            b.origin_m[1]
        );
    }
    let n = (a.rows as usize * a.cols as usize).min(a.cells.len());
    let bits = |c: &messages::MapCell| [c.cost.to_bits(), c.elevation_m.to_bits()];
    let differ: Vec<usize> = (0..n)
        .filter(|&i| bits(&a.cells[i]) != bits(&b.cells[i]))
        .collect();
    match differ.first() {
        Some(&i) => format!(
            "cost map {}: {} of {n} cells differ; the first, row {} column {}, recorded cost {} \
             at {} m, replayed cost {} at {} m",
            a.seq,
            differ.len(),
            i / a.cols.max(1) as usize,
            i % a.cols.max(1) as usize,
            a.cells[i].cost,
            a.cells[i].elevation_m,
            b.cells[i].cost,
            b.cells[i].elevation_m
        ),
        None => format!("cost map {}: its header differs", a.seq),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ridgeline_hal::ouster::Metadata;

    /// A reward of another feature binning than the configuration's is
    /// refused with why, not indexed out of its bounds.
    #[test]
    fn a_reward_of_other_features_is_refused() {
        let config = Config::default();
        let meta = Metadata::parse(&crate::runtime::run::sim_metadata_json().unwrap()).unwrap();
        let bus = PrivateFiles::new(&Domain::private("replay-test"));
        let k = config.features.bins;
        let made = |theta: Vec<f64>| {
            let given = Given {
                theta: Some(theta),
                lidar: Some(&meta),
                ins_datum: None,
            };
            Graph::new(bus.domain(), &config, given).updater()
        };
        let e = made(vec![0.0; (k + 1) * (k + 1)]).err().expect("refused");
        assert!(
            format!("{e:#}").contains(&format!("step_bins = 1 need S·k² = {}", k * k)),
            "{e:#}"
        );
        assert!(made(vec![0.0; k * k]).is_ok());
    }
}
