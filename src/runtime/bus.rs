//! The iceoryx2 services of the firmware: named `ridgeline/<topic>` in a
//! domain of their own (a configurable prefix and root path, so tests run
//! side by side and the service lives in systemd's RuntimeDirectory),
//! created by nodes that first clear what a crashed instance left.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use iceoryx2::node::{Node, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;

/// The topics, under `ridgeline/`.
pub mod topic {
    pub const LIDAR: &str = "lidar/frame";
    pub const POSE: &str = "ins/pose";
    pub const COSTMAP: &str = "costmap";
    pub const PATH: &str = "planner/path";
    pub const GOAL: &str = "goal";
    pub const COMMAND: &str = "chassis/command";
    pub const STATUS: &str = "status";
    pub const REQUEST: &str = "operator/request";
    pub const TELEOP: &str = "operator/teleop";
    pub const RECORD: &str = "operator/record";
    /// The simulated robot's true base (the chassis twin process's).
    pub const SIM_BASE: &str = "sim/base";

    /// Samples a subscriber of `topic` keeps (latest wins beyond): poses
    /// come at 100 Hz to an updater busy for milliseconds per frame, so it
    /// keeps half a second of them, and as many of the simulation's base
    /// (up to 200 Hz: a third of a second); everything else, the newest
    /// two.
    pub fn buffer(topic: &str) -> usize {
        if topic == POSE || topic == SIM_BASE {
            64
        } else {
            2
        }
    }

    /// Subscribers a service of `topic` admits: its shared memory holds
    /// (subscribers × (buffer + 2) + 1) samples, and a LiDAR frame is
    /// 4.7 MB, so its topic admits the updater and one inspecting tool.
    pub fn subscribers(topic: &str) -> usize {
        if topic == LIDAR { 2 } else { 8 }
    }
}

/// Which domain the services live in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    /// Prefix of every shared-memory object (iceoryx2's `global.prefix`).
    pub prefix: String,
    /// Where iceoryx2 keeps its service and node records; `None`: its default.
    pub root_path: Option<PathBuf>,
}

impl Default for Domain {
    fn default() -> Self {
        Self {
            prefix: "ridgeline_".into(),
            root_path: None,
        }
    }
}

impl Domain {
    /// A domain no other process shares (tests): a unique prefix and a
    /// root path under `dir`.
    pub fn isolated(dir: &std::path::Path) -> Self {
        let unique = format!(
            "rl{}x{}_",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos())
        );
        Self {
            prefix: unique,
            root_path: Some(dir.to_path_buf()),
        }
    }

    /// A domain of this process alone (the lock-step simulation's): a
    /// prefix of its pid and the clock, under iceoryx2's default root.
    pub fn private(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        Self {
            prefix: format!("rl{tag}{}x{nanos}_", std::process::id()),
            root_path: None,
        }
    }

    /// Remove what the domain leaves in /dev/shm once its nodes are gone
    /// (iceoryx2 keeps a small management segment per domain).
    pub fn remove_leftovers(&self) {
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }

    /// The domain's live nodes named `name` (another firmware's, say).
    pub fn live_nodes(&self, name: &str) -> Result<usize> {
        let config = self.config()?;
        let mut n = 0;
        Node::<iceoryx2::prelude::ipc::Service>::list(&config, |state| {
            if let NodeState::Alive(view) = state
                && view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == name)
            {
                n += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| anyhow!("cannot list the nodes of bus {:?}: {e:?}", self.prefix))?;
        Ok(n)
    }

    /// The iceoryx2 configuration of this domain.
    pub fn config(&self) -> Result<iceoryx2::config::Config> {
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = FileName::new(self.prefix.as_bytes())
            .map_err(|e| anyhow!("the bus prefix {:?} is not a file name: {e:?}", self.prefix))?;
        if let Some(root) = &self.root_path {
            let text = root.to_str().context("the bus root path is not UTF-8")?;
            let path = iceoryx2::prelude::Path::new(text.as_bytes())
                .map_err(|e| anyhow!("the bus root path {text:?} is not a path: {e:?}"))?;
            config.global.set_root_path(&path);
        }
        Ok(config)
    }
}

/// A node of `domain` named `name`, after removing the resources of the
/// domain's dead nodes (a crashed instance's); returns how many were dead.
pub fn node<S: Service>(name: &str, domain: &Domain) -> Result<(Node<S>, u64)> {
    let config = domain.config()?;
    // Count the dead first: creating a node removes them (iceoryx2's
    // cleanup_dead_nodes_on_creation), and the log should say so.
    let mut dead = 0u64;
    let _ = Node::<S>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            dead += 1;
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
    let node_name: NodeName = name
        .try_into()
        .map_err(|e| anyhow!("{name:?} is not a node name: {e:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| anyhow!("cannot create the iceoryx2 node {name:?} in domain {:?}: {e:?} (is /dev/shm mounted and writable?)", domain.prefix))?;
    let left = node.try_cleanup_dead_nodes();
    if dead > 0 || left.failed_cleanups > 0 {
        log::info!(
            "bus {:?}: removed the resources of {dead} dead nodes ({} could not be removed)",
            domain.prefix,
            left.failed_cleanups
        );
    }
    Ok((node, dead))
}

fn service_name(topic: &str) -> Result<ServiceName> {
    let name = format!("ridgeline/{topic}");
    name.as_str()
        .try_into()
        .map_err(|e| anyhow!("{name:?} is not a service name: {e:?}"))
}

type PubSub<S, T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;

/// The publish-subscribe service of `T` on `topic`: latest wins (a slow
/// reader never blocks the writer), [`topic::buffer`] samples buffered per
/// subscriber, no history.
fn service<S: Service, T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<S>,
    topic: &str,
) -> Result<PubSub<S, T>> {
    node.service_builder(&service_name(topic)?)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(topic::buffer(topic))
        .max_subscribers(topic::subscribers(topic))
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow!("cannot open or create the service ridgeline/{topic}: {e:?}"))
}

/// A publisher of `T` on `topic`.
pub fn publisher<S: Service, T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<S>,
    topic: &str,
) -> Result<Publisher<S, T, ()>> {
    service::<S, T>(node, topic)?
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow!("cannot publish on ridgeline/{topic}: {e:?}"))
}

/// A subscriber of `T` on `topic`.
pub fn subscriber<S: Service, T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<S>,
    topic: &str,
) -> Result<Subscriber<S, T, ()>> {
    service::<S, T>(node, topic)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("cannot subscribe to ridgeline/{topic}: {e:?}"))
}

/// Loan a sample, default it in place, let `fill` write it, send it:
/// the message never exists on the stack (a LiDAR frame is 4.7 MB).
/// Returns the subscribers reached.
pub fn publish_in_place<S: Service, T, E>(
    publisher: &Publisher<S, T, ()>,
    fill: impl FnOnce(&mut T) -> Result<(), E>,
) -> Result<usize>
where
    T: ZeroCopySend + PlacementDefault + std::fmt::Debug + 'static,
    E: std::error::Error + Send + Sync + 'static,
{
    let mut sample = publisher
        .loan_uninit()
        .map_err(|e| anyhow!("cannot loan a sample: {e:?}"))?;
    let ptr: *mut T = sample.payload_mut().as_mut_ptr();
    // SAFETY: `ptr` points to the loaned, properly aligned payload, which
    // `placement_default` initialises completely before it is read.
    let payload = unsafe {
        T::placement_default(ptr);
        &mut *ptr
    };
    fill(payload)?;
    // SAFETY: initialised above.
    let sample = unsafe { sample.assume_init() };
    sample
        .send()
        .map_err(|e| anyhow!("cannot send a sample: {e:?}"))
}
