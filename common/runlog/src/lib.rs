//! The run's MCAP log: every learner step's metrics and the trajectories it
//! trained on, evaluations, weights versions and events, as protobuf
//! messages whose schema (the `caadrl.v1` FileDescriptorSet) is in the file,
//! so standard MCAP readers need no project code.
//!
//! Crash safety: the writer closes a chunk at the end of every learner step
//! ([`RunLog::end_step`]), so a learner killed with SIGKILL leaves every
//! finished step readable; [`read`] recovers such a file up to its last
//! complete chunk and says so.
//!
//! Live: [`RunLog::tee`] sends the same messages to a [`live::LiveTopics`],
//! which a Foxglove WebSocket server shows as the run goes.

pub mod live;
pub mod scene;

use proto::v1;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

pub const METRICS: &str = "/train/metrics";
pub const EPISODES: &str = "/train/episodes";
pub const EVAL: &str = "/eval/results";
pub const WEIGHTS: &str = "/weights";
pub const EVENTS: &str = "/events";
/// Each evaluation's route as a `foxglove.SceneUpdate` (Foxglove's 3D panel).
pub const ROUTE: &str = "/eval/route";

/// A topic's schema: the message's full name and the FileDescriptorSet that
/// defines it (MCAP's and Foxglove's `protobuf` schema encoding).
pub struct TopicSchema {
    pub name: &'static str,
    pub data: std::borrow::Cow<'static, [u8]>,
}

/// Every topic of the log with its schema: the project's own messages
/// (`caadrl.v1`, compiled in the proto crate) and Foxglove's SceneUpdate, as
/// the Foxglove SDK defines it.
pub fn topics() -> [(&'static str, TopicSchema); 6] {
    let own = |name| TopicSchema {
        name,
        data: std::borrow::Cow::Borrowed(proto::FILE_DESCRIPTOR_SET),
    };
    let scene = <scene::SceneUpdate as foxglove::Encode>::get_schema()
        .expect("the Foxglove SDK gives SceneUpdate a schema")
        .data;
    [
        (METRICS, own("caadrl.v1.TrainMetrics")),
        (EPISODES, own("caadrl.v1.TrainedBatch")),
        (EVAL, own("caadrl.v1.EvalResult")),
        (WEIGHTS, own("caadrl.v1.WeightsInfo")),
        (EVENTS, own("caadrl.v1.RunEvent")),
        (
            ROUTE,
            TopicSchema {
                name: "foxglove.SceneUpdate",
                data: scene,
            },
        ),
    ]
}

#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: not an MCAP run log ({message})")]
    Format { path: String, message: String },
    #[error("the live view: {0}")]
    Live(String),
}

/// Writes one run's log.
pub struct RunLog {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
    path: String,
    live: Option<std::sync::Arc<live::LiveTopics>>,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl RunLog {
    /// Creates `path` (zstd-compressed chunks, summary and message indexes).
    pub fn create(path: &Path) -> Result<Self, RunLogError> {
        let p = path.display().to_string();
        let io = |e: &dyn std::fmt::Display| RunLogError::Io {
            path: p.clone(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|e| io(&e))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library("caadrl")
            .create(BufWriter::new(file))
            .map_err(|e| io(&e))?;
        let mut channels = BTreeMap::new();
        for (topic, schema) in topics() {
            let schema = writer
                .add_schema(schema.name, "protobuf", &schema.data)
                .map_err(|e| io(&e))?;
            let id = writer
                .add_channel(schema, topic, "protobuf", &BTreeMap::new())
                .map_err(|e| io(&e))?;
            channels.insert(topic, id);
        }
        Ok(RunLog {
            writer,
            channels,
            sequence: 0,
            path: p,
            live: None,
        })
    }

    /// From now on, sends every message it writes also to `live`.
    pub fn tee(&mut self, live: std::sync::Arc<live::LiveTopics>) {
        self.live = Some(live);
    }

    fn write(&mut self, topic: &'static str, m: &impl prost::Message) -> Result<(), RunLogError> {
        self.write_at(topic, m, now_ns())
    }

    fn write_at(&mut self, topic: &'static str, m: &impl prost::Message, t: u64) -> Result<(), RunLogError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = m.encode_to_vec();
        if let Some(live) = &self.live {
            live.send(topic, &bytes, t);
        }
        self.writer
            .write_to_known_channel(&header, &bytes)
            .map_err(|e| RunLogError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }

    pub fn metrics(&mut self, m: &v1::TrainMetrics) -> Result<(), RunLogError> {
        self.write(METRICS, m)
    }

    pub fn episodes(&mut self, m: &v1::TrainedBatch) -> Result<(), RunLogError> {
        self.write(EPISODES, m)
    }

    /// Writes the evaluation and, when it carries a route, that route's scene.
    pub fn eval(&mut self, m: &v1::EvalResult) -> Result<(), RunLogError> {
        let t = now_ns();
        self.write_at(EVAL, m, t)?;
        match &m.route {
            Some(r) => self.write_at(ROUTE, &crate::scene::route_scene(r, m.step, t), t),
            None => Ok(()),
        }
    }

    pub fn weights(&mut self, m: &v1::WeightsInfo) -> Result<(), RunLogError> {
        self.write(WEIGHTS, m)
    }

    pub fn event(&mut self, m: &v1::RunEvent) -> Result<(), RunLogError> {
        self.write(EVENTS, m)
    }

    /// Closes the current chunk and flushes it to the file.
    pub fn end_step(&mut self) -> Result<(), RunLogError> {
        self.writer.flush().map_err(|e| RunLogError::Io {
            path: self.path.clone(),
            message: e.to_string(),
        })
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<(), RunLogError> {
        self.writer.finish().map_err(|e| RunLogError::Io {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        Ok(())
    }
}

/// Everything read back from a log.
#[derive(Debug, Default)]
pub struct Recovered {
    pub metrics: Vec<v1::TrainMetrics>,
    pub episodes: Vec<v1::TrainedBatch>,
    pub evals: Vec<v1::EvalResult>,
    pub weights: Vec<v1::WeightsInfo>,
    pub events: Vec<v1::RunEvent>,
    /// The `/eval/route` scenes (their data is also in `evals[..].route`).
    pub scenes: Vec<scene::SceneUpdate>,
    /// None for a complete file; otherwise why reading stopped early.
    pub truncated: Option<String>,
    pub messages: usize,
}

impl Recovered {
    /// Appends the log of a resumed run (`run-from-step-N.mcap`). Steps of
    /// this log from the resumed one's first step on were redone after the
    /// checkpoint it resumed from, so they are replaced rather than kept twice.
    pub fn append(&mut self, next: Recovered) {
        if let Some(first) = next.metrics.first().map(|m| m.step) {
            self.metrics.retain(|m| m.step < first);
            self.episodes.retain(|e| e.step < first);
            self.evals.retain(|e| e.step < first);
            self.weights.retain(|w| w.version < first);
        }
        self.metrics.extend(next.metrics);
        self.episodes.extend(next.episodes);
        self.evals.extend(next.evals);
        self.weights.extend(next.weights);
        self.events.extend(next.events);
        self.scenes.extend(next.scenes);
        self.messages += next.messages;
        // Only the last log may be cut short without losing steps in the middle.
        self.truncated = next
            .truncated
            .or(self.truncated.take().map(|t| format!("an earlier log: {t}")));
    }
}

/// Reads a log, or as much of a truncated one as its complete chunks hold.
pub fn read(path: &Path) -> Result<Recovered, RunLogError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| RunLogError::Io {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let format = |m: String| RunLogError::Format {
        path: p.clone(),
        message: m,
    };
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| format(e.to_string()))?;
    let mut out = Recovered::default();
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        let data = &m.data[..];
        let bad = |e: prost::DecodeError| format(format!("a message on {}: {e}", m.channel.topic));
        use prost::Message;
        match m.channel.topic.as_str() {
            METRICS => out.metrics.push(v1::TrainMetrics::decode(data).map_err(bad)?),
            EPISODES => out.episodes.push(v1::TrainedBatch::decode(data).map_err(bad)?),
            EVAL => out.evals.push(v1::EvalResult::decode(data).map_err(bad)?),
            WEIGHTS => out.weights.push(v1::WeightsInfo::decode(data).map_err(bad)?),
            EVENTS => out.events.push(v1::RunEvent::decode(data).map_err(bad)?),
            ROUTE => out.scenes.push(scene::SceneUpdate::decode(data).map_err(bad)?),
            _ => {}
        }
        out.messages += 1;
    }
    if out.truncated.is_none() && !bytes.ends_with(mcap::MAGIC) {
        out.truncated = Some("the file ends without MCAP's closing magic (the writer was killed?)".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_steps(path: &Path, steps: u64) -> RunLog {
        let mut log = RunLog::create(path).unwrap();
        log.event(&v1::RunEvent {
            kind: "config".into(),
            text: "run = \"x\"".into(),
            ..Default::default()
        })
        .unwrap();
        for step in 1..=steps {
            log.metrics(&v1::TrainMetrics {
                step,
                loss: step as f64 * 0.5,
                ..Default::default()
            })
            .unwrap();
            // Varied tours, so chunks do not compress to nothing.
            let rollouts = (0..50u32)
                .map(|k| v1::Rollout {
                    actions: (0..100u32)
                        .map(|i| (i * 7919 + k * 104729 + step as u32 * 15485863) % 997)
                        .collect(),
                    behaviour_log_prob: -1.0,
                    cost: 2.0,
                })
                .collect();
            log.episodes(&v1::TrainedBatch {
                step,
                batch: Some(v1::TrajectoryBatch {
                    actor_id: 3,
                    rollouts,
                    ..Default::default()
                }),
            })
            .unwrap();
            if step % 10 == 0 {
                log.eval(&v1::EvalResult {
                    step,
                    mean_cost: 3.0,
                    route: Some(v1::Route {
                        instance: "v0".into(),
                        coords: vec![0.5, 0.5, 0.2, 0.2, 0.8, 0.8],
                        tour: vec![1, 2],
                        cost: 1.7,
                        reference: f64::NAN,
                    }),
                    ..Default::default()
                })
                .unwrap();
            }
            log.end_step().unwrap();
        }
        log
    }

    #[test]
    fn round_trip_and_a_killed_writer_leaves_every_finished_step() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        write_steps(&path, 20).finish().unwrap();
        let r = read(&path).unwrap();
        assert_eq!(r.truncated, None);
        assert_eq!((r.metrics.len(), r.episodes.len(), r.events.len()), (20, 20, 1));
        assert_eq!(r.metrics[19].loss, 10.0);
        assert_eq!(r.events[0].text, "run = \"x\"");
        // Each evaluation with a route brings its Foxglove scene.
        assert_eq!((r.evals.len(), r.scenes.len()), (2, 2));
        assert_eq!(r.evals[1].route.as_ref().unwrap().tour, vec![1, 2]);
        assert_eq!(r.scenes[1].entities[0].id, "v0");
        assert_eq!(r.scenes[1].entities[0].lines[1].points.len(), 3);

        // Killed after step 20: no summary, no closing magic; all 20 steps read.
        let killed = dir.path().join("killed.mcap");
        std::mem::forget(write_steps(&killed, 20));
        let r = read(&killed).unwrap();
        assert!(r.truncated.is_some());
        assert_eq!((r.metrics.len(), r.episodes.len()), (20, 20));

        // Killed in the middle of writing a chunk: the steps before it survive.
        let bytes = std::fs::read(&killed).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let r = read(&cut).unwrap();
        assert!(r.truncated.is_some());
        let n = r.metrics.len();
        assert!(n > 2 && n < 20, "{n} steps recovered");
        assert!(r.metrics.iter().enumerate().all(|(k, m)| m.step == k as u64 + 1));
        assert_eq!(r.episodes.len(), n);
    }
}
