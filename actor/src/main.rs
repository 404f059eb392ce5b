//! The rollout actor. Not built yet: it arrives with the actor-learner issue.

fn main() -> anyhow::Result<()> {
    anyhow::bail!(
        "the actor is not built yet: rollouts and the learner connection arrive with the actor-learner issue; \
         today `learner eval` and `learner generate` are what runs"
    )
}
