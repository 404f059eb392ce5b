//! The defaults `--help` states, taken from the configuration types
//! themselves ([`ServeConfig::default`], [`OptimConfig::default`]) rather
//! than written into each flag's doc comment, so the two cannot disagree.

use crate::config::ServeConfig;
use training::OptimConfig;

/// A TOML value as `--help` shows it; none for tables and arrays.
fn shown(v: &toml::Value) -> Option<String> {
    match v {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Table(_) | toml::Value::Array(_) => None,
        other => Some(other.to_string()),
    }
}

/// The optimiser flags' defaults, by flag id: [`OptimConfig::default`]'s fields.
pub fn optim_defaults() -> std::collections::BTreeMap<String, String> {
    let optim = toml::Value::try_from(OptimConfig::default()).expect("the default optimiser config serialises");
    let table = optim.as_table().expect("a table");
    table.iter().filter_map(|(k, v)| Some((k.clone(), shown(v)?))).collect()
}

/// What `--help` shows as the default of each server flag, by flag id: the
/// value of the field of the same name in [`ServeConfig::default`] (and in
/// its `[optim]`), and for the settings whose default is not a value, what
/// happens without them.
pub fn default_values() -> std::collections::BTreeMap<String, String> {
    let config = toml::Value::try_from(ServeConfig::default()).expect("the default config serialises");
    let table = config.as_table().expect("a table");
    let mut out: std::collections::BTreeMap<String, String> =
        table.iter().filter_map(|(k, v)| Some((k.clone(), shown(v)?))).collect();
    for (id, what) in [
        ("max_steps", "none"),
        ("max_time", "none"),
        ("max_epochs", "none"),
        ("log_dir", "runs/RUN"),
        ("actor_bin", "`actor` beside this executable"),
        ("live", "none"),
    ] {
        out.entry(id.into()).or_insert_with(|| what.into());
    }
    // The switches (--resume, ...) are off unless given; their help says so.
    out.retain(|_, v| v != "false");
    out.extend(optim_defaults());
    out
}

/// `cmd`, whose arguments include [`ServeArgs`]' flags and whose `train`
/// subcommand has the optimiser's, with each of those flags' help ending in
/// its default ([`default_values`], [`optim_defaults`]).
pub fn with_defaults(cmd: clap::Command) -> clap::Command {
    let cmd = annotate(cmd, &default_values());
    cmd.mut_subcommand("train", |train| annotate(train, &optim_defaults()))
}

/// Appends ` [default: V]` to the help of each argument of `cmd` whose id has a V in `defaults`.
fn annotate(cmd: clap::Command, defaults: &std::collections::BTreeMap<String, String>) -> clap::Command {
    let ids: Vec<String> = cmd.get_arguments().map(|a| a.get_id().to_string()).collect();
    ids.into_iter().fold(cmd, |cmd, id| match defaults.get(&id) {
        Some(v) => cmd.mut_arg(&id, |a| {
            let tail = format!(" [default: {v}]");
            let help = a.get_help().map(|h| format!("{h}{tail}"));
            let long = a.get_long_help().map(|h| format!("{h}{tail}"));
            let a = match help {
                Some(h) => a.help(h),
                None => a,
            };
            match long {
                Some(h) => a.long_help(h),
                None => a,
            }
        }),
        None => cmd,
    })
}
