//! The run config's tests: files and flags merged, every bad field named.

use super::*;

/// What `args` say when the file at `path` reads `toml`: the config must be refused.
fn refusal(args: &ServeArgs, path: &Path, toml: &str) -> String {
    std::fs::write(path, toml).unwrap();
    format!("{:#}", args.resolve().unwrap_err())
}

#[test]
fn flags_override_the_file_and_bad_fields_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.toml");
    std::fs::write(&path, "run = \"a\"\nbatch_size = 64\n[model]\nn_layers = 2\n").unwrap();
    let args = ServeArgs {
        config: Some(path.clone()),
        batch_size: Some(16),
        ..Default::default()
    };
    let c = args.resolve().unwrap();
    assert_eq!((c.run.as_str(), c.batch_size, c.model.n_layers), ("a", 16, 2));
    assert_eq!(toml::from_str::<ServeConfig>(&toml::to_string(&c).unwrap()).unwrap(), c);
    let e = refusal(&args, &path, "batch_sise = 64\n");
    assert!(e.contains("batch_sise"), "{e}");
    let e = refusal(&args, &path, "[optim]\nlr_milestones = [500, 300]\n");
    assert!(e.contains("optim.lr_milestones"), "{e}");
    let e = refusal(&args, &path, "actor_batch = 30\n[optim]\nsymmetries = 3\n");
    assert!(
        e.contains("batch_size (16)") && e.contains("optim.symmetries (3)"),
        "{e}"
    );
    let e = refusal(&args, &path, "[optim]\nsymmetries = 9\n");
    assert!(e.contains("optim.symmetries must be between 1"), "{e}");
    let e = refusal(&args, &path, "[optim]\nleader_weight = 0.5\n");
    assert!(e.contains("optim.leader_weight must be a number >= 1"), "{e}");
    let e = refusal(&args, &path, "[optim]\nself_imitation = -1\n");
    assert!(e.contains("optim.self_imitation must be a number >= 0"), "{e}");
    let e = refusal(&args, &path, "[optim]\nself_imitation = 0\nimitation_samples = 16\n");
    assert!(
        e.contains("optim.imitation_samples = 16 needs optim.self_imitation or optim.imitation_starts > 0"),
        "{e}"
    );
    let e = refusal(&args, &path, "[optim]\nself_imitation = 0\nimitation_search = true\n");
    assert!(
        e.contains("optim.imitation_search = true needs optim.self_imitation or optim.imitation_starts > 0"),
        "{e}"
    );
    let e = refusal(&args, &path, "[optim]\nimitation_starts = -0.5\n");
    assert!(e.contains("optim.imitation_starts must be a number >= 0"), "{e}");
    let e = refusal(&args, &path, "[optim]\nimitation_search = 1\n");
    assert!(e.contains("imitation_search"), "{e}");
    let exact = "[optim]\nimitation_targets = \"learner\"\nimitation_exact = true\n";
    let e = refusal(&args, &path, &format!("problem = \"pdp40-uniform\"\n{exact}"));
    assert!(
        e.contains("optim.imitation_exact = true: the exact DP for n = 20 pairs")
            && e.contains("problem = pdp40-uniform"),
        "{e}"
    );
    std::fs::write(&path, format!("problem = \"pdp20-uniform\"\n{exact}")).unwrap();
    assert!(args.resolve().unwrap().optim.imitation_exact, "pdp20's DP fits");
    let e = refusal(&args, &path, "actor_nice = 20\n");
    assert!(e.contains("actor_nice (20) must be 0 to 19"), "{e}");
    let inline = ServeArgs {
        inline: true,
        ..args.clone()
    };
    let e = refusal(&inline, &path, "actors = 2\n");
    assert!(e.contains("inline") && e.contains("actors is 2"), "{e}");
    let e = refusal(&args, &path, "problem = \"pdp7-cluster\"\n");
    assert!(e.contains("pdp7"), "{e}");
    let e = format!(
        "{:#}",
        ServeArgs {
            run: Some("a/b".into()),
            ..Default::default()
        }
        .resolve()
        .unwrap_err()
    );
    assert!(e.contains("run name"), "{e}");
}

/// `checkpoints/train.sh` hands these files to the learner as they are.
#[test]
fn every_shipped_training_config_is_accepted() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints");
    let mut schedules = 0;
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path().join("train.toml");
        if !path.exists() {
            continue;
        }
        // Read and checked as the learner does, less the paths (relative
        // to the repository root, where train.sh runs).
        let c = read_config(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        c.model.validate().unwrap();
        c.optim.check().unwrap();
        schedules += !c.optim.lr_milestones.is_empty() as usize;
        seen += 1;
    }
    let shipped = std::fs::read_dir(&dir)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().join("model.bpk").is_file())
        .count();
    assert!(shipped > 0, "no shipped policy in {}", dir.display());
    assert_eq!(seen, shipped, "every shipped policy has its train.toml");
    assert!(schedules > 0, "none with a rate schedule: lr_milestones went unread");
}
