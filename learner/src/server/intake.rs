//! Everything that arrives from the actors, received in order: decoded,
//! checked and queued by the assembler, with every count kept.

use super::records::ActorRecord;
use proto::v1;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use transport::intake::{Accounting, Assembler, Offer, RejectReason};
use transport::wire::batch_from_wire;
use transport::{Hub, Inbound};

/// Everything that arrived: the assembler with its counts, per-actor records
/// and the gate means of the batches queued for the next step.
pub(super) struct Intake {
    pub(super) n: usize,
    pub(super) per_instance: usize,
    pub(super) assembler: Assembler,
    pub(super) actors: BTreeMap<u32, ActorRecord>,
    pub(super) p_stay: Vec<(usize, f64)>,
    /// For the log's /events: joins and rejections since the last step.
    pub(super) events: Vec<v1::RunEvent>,
}

impl Intake {
    /// Decodes, checks and queues one arrival, keeping every count and
    /// noting joins and rejections for the log.
    pub(super) fn receive(&mut self, hub: &Hub, inb: Inbound, version: u64) {
        let m = &inb.batch;
        let (actor, worker, p) = (m.actor_id, m.worker_id, m.mean_p_stay);
        if !self.actors.contains_key(&actor) {
            self.events.push(v1::RunEvent {
                step: version,
                kind: "actor_joined".into(),
                actor_id: actor,
                ..Default::default()
            });
        }
        let rec = self.actors.entry(actor).or_default();
        rec.batches += 1;
        rec.trajectories += m.rollouts.len() as u64;
        if rec.first_batch_version.is_none() {
            rec.first_batch_version = Some(m.weights_version);
            rec.version_at_first_batch = Some(version);
        }
        let offer = match batch_from_wire(m) {
            Err(r) => {
                self.assembler.count_rejected(m.rollouts.len() as u64, r.reason);
                Offer::Rejected(r)
            }
            Ok(b) => {
                let instances = b.instances.len();
                let o = self.assembler.offer(b, version, self.n, self.per_instance);
                if o == Offer::Queued && p.is_finite() {
                    self.p_stay.push((instances, p));
                }
                o
            }
        };
        hub.took(m.instances.len(), self.assembler.pending_instances());
        if let Some(t) = inb.tally {
            let counter = match offer {
                Offer::Queued => &t.accepted,
                Offer::DroppedStale { .. } => &t.dropped_stale,
                Offer::Rejected(_) => &t.rejected,
            };
            counter.fetch_add(1, Ordering::Relaxed);
            t.processed.fetch_add(1, Ordering::Relaxed);
        }
        if let Offer::Rejected(r) = offer {
            rec.rejected_batches += 1;
            eprintln!("learner: rejected a batch of actor {actor} worker {worker}: {r}");
            self.events.push(v1::RunEvent {
                step: version,
                kind: "rejected".into(),
                text: r.detail,
                actor_id: actor,
                reason: r.reason.name().into(),
                ..Default::default()
            });
        }
    }
}

/// Rejected trajectories by reason name, for summary.json and the MCAP log.
pub(super) fn by_reason(acc: &Accounting) -> impl Iterator<Item = (String, u64)> + '_ {
    RejectReason::ALL
        .iter()
        .zip(acc.rejected)
        .map(|(r, c)| (r.name().to_string(), c))
}

pub(super) fn take_mean(v: &mut Vec<(usize, f64)>) -> Option<f64> {
    let w: usize = v.iter().map(|x| x.0).sum();
    let mean = (w > 0).then(|| v.iter().map(|x| x.0 as f64 * x.1).sum::<f64>() / w as f64);
    v.clear();
    mean
}
