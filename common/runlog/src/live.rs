//! The run's topics as live Foxglove channels: a [`RunLog`](crate::RunLog)
//! given a [`LiveTopics`] by [`RunLog::tee`](crate::RunLog::tee) sends each
//! message it writes to the file also to these channels, with the same
//! schema, so a Foxglove WebSocket server on the topics' context (the
//! learner's `--live PORT`, served by `transport::live`) shows the run as it
//! goes, exactly as the file will replay it.
//!
//! Every topic but `/train/episodes` goes live: the trained trajectories are
//! megabytes a step and no panel draws them. The last evaluation and its
//! route are kept and sent to each client that subscribes to them, so one
//! connecting between evaluations sees the current route at once.

use crate::{EPISODES, EVAL, ROUTE, RunLogError, topics};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// Topics whose last message a subscriber gets when it subscribes.
const LATCHED: [&str; 2] = [EVAL, ROUTE];

/// The live channels of a run, on their own Foxglove context (not the SDK's
/// global one, so two runs in one process, as in tests, stay apart).
pub struct LiveTopics {
    context: Arc<Context>,
    shared: Arc<Shared>,
}

struct Shared {
    channels: BTreeMap<&'static str, Arc<RawChannel>>,
    /// The last message of each latched topic and its log time.
    latest: Mutex<BTreeMap<&'static str, (Vec<u8>, u64)>>,
}

impl LiveTopics {
    /// Advertises every live topic with its schema on a new context.
    pub fn new() -> Result<Self, RunLogError> {
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for (topic, schema) in topics() {
            if topic == EPISODES {
                continue;
            }
            let channel = context
                .channel_builder(topic)
                .message_encoding("protobuf")
                .schema(foxglove::Schema::new(schema.name, "protobuf", schema.data))
                .build_raw()
                .map_err(|e| RunLogError::Live(format!("channel {topic}: {e}")))?;
            channels.insert(topic, channel);
        }
        let shared = Arc::new(Shared {
            channels,
            latest: Mutex::new(BTreeMap::new()),
        });
        Ok(LiveTopics { context, shared })
    }

    /// The context a WebSocket server serves these channels from.
    pub fn context(&self) -> &Arc<Context> {
        &self.context
    }

    /// What the WebSocket server calls on subscriptions: it hands a new
    /// subscriber of a latched topic that topic's last message.
    pub fn listener(&self) -> Arc<dyn ServerListener> {
        Arc::new(Latch(self.shared.clone()))
    }

    /// The topics that go live.
    pub fn topics(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.shared.channels.keys().copied()
    }

    /// Sends one encoded message, stamped `log_time_ns`; a no-op for a topic
    /// that does not go live or one no client subscribes to. Never blocks: a
    /// slow client loses its oldest messages, not the learner its time.
    pub(crate) fn send(&self, topic: &str, message: &[u8], log_time_ns: u64) {
        let Some((&topic, channel)) = self.shared.channels.get_key_value(topic) else {
            return;
        };
        if LATCHED.contains(&topic) {
            let mut latest = self.shared.latest.lock().unwrap_or_else(|e| e.into_inner());
            latest.insert(topic, (message.to_vec(), log_time_ns));
        }
        if channel.has_sinks() {
            channel.log_with_meta(message, at(log_time_ns));
        }
    }
}

fn at(log_time_ns: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(log_time_ns),
    }
}

struct Latch(Arc<Shared>);

impl ServerListener for Latch {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let topic = channel.topic();
        let latest = self.0.latest.lock().unwrap_or_else(|e| e.into_inner());
        if let (Some((message, t)), Some(ch), Some(sink)) =
            (latest.get(topic), self.0.channels.get(topic), client.sink_id())
        {
            ch.log_with_meta_to_sink(message, at(*t), Some(sink));
        }
    }
}

impl Drop for LiveTopics {
    fn drop(&mut self) {
        for channel in self.shared.channels.values() {
            channel.close();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::METRICS;

    #[test]
    fn every_topic_but_the_episodes_goes_live_with_the_files_schema() {
        let live = LiveTopics::new().unwrap();
        let topics: Vec<_> = live.topics().collect();
        assert!(!topics.contains(&EPISODES));
        assert!(topics.contains(&METRICS) && topics.contains(&ROUTE), "{topics:?}");
        let route = &live.shared.channels[ROUTE];
        let schema = route.schema().unwrap();
        assert_eq!(schema.name, "foxglove.SceneUpdate");
        assert_eq!(route.message_encoding(), "protobuf");
        // Without a subscriber, sending costs nothing and fails nothing.
        live.send(METRICS, b"\x08\x01", 1);
        live.send(EPISODES, b"ignored", 1);
        live.send(ROUTE, b"\x0a\x00", 2);
        let latest = live.shared.latest.lock().unwrap();
        assert_eq!(latest.get(ROUTE), Some(&(b"\x0a\x00".to_vec(), 2)), "the route is kept");
        assert!(!latest.contains_key(METRICS), "metrics are not");
    }
}
