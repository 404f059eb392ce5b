//! Shutdown: what arrived but was not trained is counted, the final
//! checkpoint and validation, the actors told the run is over, and the
//! run's summary.

use super::files::final_checkpoint;
use super::intake::by_reason;
use super::refusals::all_refused;
use super::{Server, Summary};
use anyhow::Result;
use proto::v1;
use std::sync::atomic::Ordering;

impl Server<'_> {
    /// Ends the run: drains the intake, checkpoints, validates the final
    /// weights if that was not just done, stops the transports and actors,
    /// closes the log and writes `summary.json`.
    pub(super) fn finish(mut self) -> Result<Summary> {
        let interrupted = self.stop.load(Ordering::Relaxed);
        self.progress.bar.finish_and_clear();
        self.drain_intake();
        let ckpt = final_checkpoint(&self.learner, &self.ckpt, &self.cfg.run)?;
        let steps_this_run = self.learner.step - self.clock.start_step;
        let seconds = self.clock.start.elapsed().as_secs_f64();
        eprintln!(
            "learner: {} at step {} ({steps_this_run} steps in {seconds:.1} s); checkpoint in {}",
            if interrupted { "interrupted" } else { "finished" },
            self.learner.step,
            ckpt.display()
        );
        // The weights at the end were validated already when the last step was
        // an --eval-every one, or when this run trained nothing (a resume at its budget).
        let validated = self.evaluated_at == Some(self.learner.step) || steps_this_run == 0;
        if !interrupted
            && !validated
            && let Some(v) = &self.validation
        {
            let r = v.run(&self.learner);
            self.last_val = Some(r.mean_cost);
            self.log.eval(&r)?;
        }
        // Tell actors the run is over, give them a moment, then stop serving;
        // then the count of what arrived after the intake closed is final.
        self.hub.finish();
        let restarts = self.transports.take().map_or(0, |t| t.stop(self.supervisor.as_mut()));
        self.intake
            .assembler
            .count_dropped_at_shutdown(self.hub.late_trajectories());
        self.log_events()?;
        self.log.event(&self.finished_event(interrupted))?;
        let summary = self.summary(steps_this_run, seconds, restarts, interrupted);
        self.log.finish()?;
        if let (Some(c), Some(v)) = (self.last_val, &self.cfg.validate) {
            eprintln!("learner: validation {}: greedy mean cost {c:.4}", v.display());
        }
        std::fs::write(
            self.log_dir.join("summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
        Ok(summary)
    }

    /// Whatever arrived but was not trained on is counted, never silently
    /// lost: once the intake is closed nothing more enters the inbox (later
    /// arrivals are counted by the hub), so this drain sees all of it.
    fn drain_intake(&mut self) {
        self.hub.close_intake();
        while let Ok(inb) = self.inbox.try_recv() {
            self.intake.receive(&self.hub, inb, self.learner.step);
        }
        self.intake.assembler.shutdown();
    }

    /// The log's last event, with the run's accounting.
    fn finished_event(&self, interrupted: bool) -> v1::RunEvent {
        let acc = &self.intake.assembler.accounting;
        v1::RunEvent {
            step: self.learner.step,
            kind: "finished".into(),
            text: if interrupted { "interrupted" } else { "budget reached" }.into(),
            accounting: Some(v1::Accounting {
                received: acc.received,
                trained: acc.trained,
                dropped_stale: acc.dropped_stale,
                rejected: by_reason(acc).collect(),
                dropped_at_shutdown: acc.dropped_at_shutdown,
                refused_messages: all_refused(&self.hub).into_iter().collect(),
            }),
            ..Default::default()
        }
    }

    fn summary(&self, steps_this_run: u64, seconds: f64, restarts: u64, interrupted: bool) -> Summary {
        let acc = self.intake.assembler.accounting.clone();
        let per_s = |x: f64| x / seconds.max(1e-9);
        Summary {
            run: self.cfg.run.clone(),
            steps: self.learner.step,
            steps_this_run,
            seconds,
            instances_per_s: per_s((steps_this_run * self.cfg.batch_size as u64) as f64),
            steps_per_s: per_s(steps_this_run as f64),
            idle_fraction: per_s((self.clock.waited_total + self.clock.waited).as_secs_f64()),
            rollouts_received_per_s: per_s(acc.received as f64),
            received: acc.received,
            trained: acc.trained,
            dropped_stale: acc.dropped_stale,
            rejected: by_reason(&acc).collect(),
            dropped_at_shutdown: acc.dropped_at_shutdown,
            refused_messages: all_refused(&self.hub),
            actor_restarts: restarts,
            validation: self.last_val,
            interrupted,
            actors: self.intake.actors.clone(),
            grpc_address: self.grpc_address.clone(),
        }
    }
}
