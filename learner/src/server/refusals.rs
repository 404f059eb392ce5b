//! Messages the transports refused outright (see [`Refusal`]): a line on
//! stderr and a `refused` event in the MCAP log for each reason that saw new
//! ones since the last look, so a flood of garbage costs one event per step.

use proto::v1;
use std::collections::BTreeMap;
use transport::{Hub, Refusal};

/// How many of each reason the log has heard of already.
#[derive(Default)]
pub struct RefusalLog {
    logged: BTreeMap<&'static str, u64>,
}

impl RefusalLog {
    /// Events for the refusals since the last call, at learner step `step`.
    pub fn new_events(&mut self, hub: &Hub, step: u64) -> Vec<v1::RunEvent> {
        let mut events = Vec::new();
        for (reason, count, detail) in hub.refusals() {
            let logged = self.logged.entry(reason.name()).or_default();
            if count <= *logged {
                continue;
            }
            let text = format!(
                "{} refused ({}), the newest: {}",
                count - *logged,
                what(reason),
                detail.unwrap_or_default()
            );
            eprintln!("learner: {text}");
            *logged = count;
            events.push(v1::RunEvent {
                step,
                kind: "refused".into(),
                reason: reason.name().into(),
                text,
                ..Default::default()
            });
        }
        events
    }
}

/// Every reason with its count so far, zeros included (summary.json and the
/// finished event keep them, where a reader looks for a reason by name).
pub fn all_refused(hub: &Hub) -> BTreeMap<String, u64> {
    hub.refusals()
        .into_iter()
        .map(|(r, c, _)| (r.name().to_string(), c))
        .collect()
}

fn what(reason: Refusal) -> &'static str {
    match reason {
        Refusal::Malformed => "messages that are not the protobuf expected",
        Refusal::WrongVersion => "messages of another protocol version",
        Refusal::UnknownRun => "messages for another run",
        Refusal::Oversized => "messages over --max-message-mib",
        Refusal::Unauthenticated => "gRPC calls without the right auth token",
    }
}
