//! `[study.sweep]` (issue 16): a study over variants of one config — dotted keys mapped to
//! lists of values, crossed or zipped (`study.sweep_mode`), each point a named variant whose
//! config is the study's with those keys set. Pure: variants from a resolved config, no I/O.
//!
//! A key is a path through the resolved config as TOML spells it: `replay.align.window_s` (a
//! section's key), `systems.a.errors.gyro.bias` (a scenario key: the config's top level), with
//! `*` for every key at that level (`systems.*.turntable.slot_s`). Each variant is checked as a
//! whole config is (unknown keys, types, ranges), naming the variant and the key.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{from_value_json, PipelineError, Resolved, SECTIONS};

/// How the lists of `[study.sweep]` combine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SweepMode {
    /// Every combination (the lists' lengths multiplied).
    #[default]
    Cross,
    /// The k-th values of every list together (the lists equally long).
    Zip,
}

/// Dotted key → the values it takes.
pub type Sweep = BTreeMap<String, Vec<toml::Value>>;

/// One point of a sweep.
#[derive(Debug, Clone)]
pub struct Variant {
    /// `slot_s-60`, `bias-2__slot_s-120`: the keys' last segments and the values (a list or
    /// table value by its 1-based place in its list); safe in a path and a Hive partition.
    pub name: String,
    /// The keys as given with the values they take here.
    pub values: Vec<(String, serde_json::Value)>,
    /// The value of each key as a number, where it is one (for plots against it).
    pub numeric: Vec<Option<f64>>,
    pub resolved: Resolved,
}

/// The variants of `r`'s sweep, in order (none without a sweep).
pub fn variants(r: &Resolved) -> Result<Vec<Variant>, PipelineError> {
    let st = &r.config.study;
    if st.sweep.is_empty() {
        return Ok(Vec::new());
    }
    let bad = |m: String| PipelineError::Config(format!("{}: study.sweep: {m}", r.source));
    let keys: Vec<&String> = st.sweep.keys().collect();
    let lists: Vec<Vec<serde_json::Value>> = st
        .sweep
        .values()
        .map(|l| l.iter().map(|v| serde_json::to_value(v).unwrap_or(serde_json::Value::Null)).collect())
        .collect();
    if let Some(k) = keys.iter().zip(&lists).find(|(_, l)| l.is_empty()).map(|(k, _)| k) {
        return Err(bad(format!("\"{k}\" has no values")));
    }
    const MAX_VARIANTS: usize = 10_000;
    let count = match st.sweep_mode {
        SweepMode::Cross => lists.iter().try_fold(1usize, |n, l| n.checked_mul(l.len())),
        SweepMode::Zip => Some(lists[0].len()),
    };
    if count.is_none_or(|n| n > MAX_VARIANTS) {
        return Err(bad(format!("more than {MAX_VARIANTS} variants")));
    }
    let points: Vec<Vec<usize>> = match st.sweep_mode {
        SweepMode::Cross => lists.iter().fold(vec![Vec::new()], |acc, l| {
            acc.iter().flat_map(|p| (0..l.len()).map(move |i| [p.as_slice(), &[i]].concat())).collect()
        }),
        SweepMode::Zip => {
            let n = lists[0].len();
            if lists.iter().any(|l| l.len() != n) {
                let lens: Vec<String> = keys.iter().zip(&lists).map(|(k, l)| format!("{k}: {}", l.len())).collect();
                return Err(bad(format!("sweep_mode = \"zip\" needs lists of one length ({})", lens.join(", "))));
            }
            (0..n).map(|i| vec![i; lists.len()]).collect()
        }
    };
    if !st.sweep_names.is_empty() && st.sweep_names.len() != points.len() {
        return Err(bad(format!("sweep_names has {} names for {} variants", st.sweep_names.len(), points.len())));
    }
    let mut base = r.to_json();
    // A variant is not itself a sweep.
    if let Some(s) = base.get_mut("study").and_then(|s| s.as_object_mut()) {
        s.remove("sweep");
        s.remove("sweep_mode");
        s.remove("sweep_names");
    }
    let mut out: Vec<Variant> = Vec::new();
    for p in points {
        let mut v = base.clone();
        let mut values = Vec::new();
        let mut parts = Vec::new();
        for ((key, list), &i) in keys.iter().zip(&lists).zip(&p) {
            let val = &list[i];
            set_key(&mut v, key, val, r.scenario.is_some()).map_err(|m| bad(format!("\"{key}\": {m}")))?;
            values.push((key.to_string(), val.clone()));
            parts.push(format!("{}-{}", leaf(key), value_label(val, i)));
        }
        let mut name = match st.sweep_names.get(out.len()) {
            Some(n) => sanitize(n),
            None => sanitize(&parts.join("__")),
        };
        if out.iter().any(|o| o.name == name) {
            if !st.sweep_names.is_empty() {
                return Err(bad(format!("sweep_names: \"{name}\" twice")));
            }
            name = format!("{name}__{}", out.len() + 1);
        }
        let resolved = resolve(r, v, &name)?;
        let numeric = values.iter().map(|(_, x)| x.as_f64()).collect();
        out.push(Variant { name, values, numeric, resolved });
    }
    Ok(out)
}

/// The last segment of a dotted key.
fn leaf(key: &str) -> &str {
    key.rsplit('.').next().unwrap_or(key)
}

/// A scalar as itself, anything else by its 1-based place in its list.
fn value_label(v: &serde_json::Value, i: usize) -> String {
    match v {
        serde_json::Value::Number(n) => n.to_string(),
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Bool(b) => b.to_string(),
        _ => format!("{}", i + 1),
    }
}

/// Letters, digits and `.+-_` kept, anything else `_` (a path segment and a Hive value).
fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || ".+-_".contains(c) { c } else { '_' }).collect()
}

/// Sets `key` in the resolved config's JSON (`{run, study, …, scenario}`): a section's key in its
/// section, any other in the scenario.
fn set_key(root: &mut serde_json::Value, key: &str, val: &serde_json::Value, has_scenario: bool) -> Result<(), String> {
    let segs: Vec<&str> = key.split('.').collect();
    if segs.iter().any(|s| s.is_empty()) {
        return Err("an empty key segment".into());
    }
    // Keys the study reads once for all variants (its seeds, where its scenario comes from)
    // would make variants that differ in name only.
    if segs[0] == "study" || (segs[0] == "run" && segs.get(1).is_some_and(|k| ["scenario", "logs", "out"].contains(k)))
    {
        return Err("the study's own keys (study.*, run.scenario, run.logs, run.out) cannot be swept".into());
    }
    let (target, path) = if SECTIONS.contains(&segs[0]) {
        (root, &segs[..])
    } else if has_scenario {
        (root.get_mut("scenario").ok_or("no scenario")?, &segs[..])
    } else {
        return Err("a scenario key, and the config has no scenario".into());
    };
    match set_path(target, path, val)? {
        0 => Err("`*` matches no key".into()),
        _ => Ok(()),
    }
}

/// Sets the value at `path` below `v` (`*`: under every key there); returns how many were set.
fn set_path(v: &mut serde_json::Value, path: &[&str], val: &serde_json::Value) -> Result<usize, String> {
    if v.is_null() {
        *v = serde_json::Value::Object(Default::default());
    }
    let obj = v.as_object_mut().ok_or_else(|| format!("`{}` is below a value that is not a table", path[0]))?;
    let (head, rest) = (path[0], &path[1..]);
    if head == "*" {
        let mut n = 0;
        for child in obj.values_mut() {
            n += if rest.is_empty() {
                *child = val.clone();
                1
            } else {
                set_path(child, rest, val)?
            };
        }
        return Ok(n);
    }
    if rest.is_empty() {
        obj.insert(head.to_string(), val.clone());
        return Ok(1);
    }
    set_path(obj.entry(head.to_string()).or_insert(serde_json::Value::Null), rest, val)
}

/// A variant's JSON back to a checked, typed config.
fn resolve(r: &Resolved, mut v: serde_json::Value, name: &str) -> Result<Resolved, PipelineError> {
    let source = format!("{} (variant {name})", r.source);
    let scenario = match v.as_object_mut().and_then(|o| o.remove("scenario")) {
        Some(s) => Some(from_value_json(s, "scenario").map_err(|e| PipelineError::Config(format!("{source}: {e}")))?),
        None => None,
    };
    let config = from_value_json(v, "").map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
    let out = Resolved {
        config,
        scenario,
        base_dir: r.base_dir.clone(),
        source,
        env_overrides: r.env_overrides.clone(),
        unused_scenario_keys: r.unused_scenario_keys.clone(),
    };
    out.validate()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::super::parse;
    use super::*;
    use std::path::Path;

    fn sample(extra: &str) -> Result<Vec<Variant>, PipelineError> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data");
        let text = format!("[run]\nscenario = \"paper-typical-static.toml\"\n{extra}");
        variants(&parse(&text, "c.toml", &dir, &[])?)
    }

    #[test]
    fn crossed_zipped_and_wildcard_keys_make_named_checked_variants() {
        let v = sample(
            "[study.sweep]\n\"systems.*.turntable.slot_s\" = [60, 120]\n\"systems.a.errors.gyro.bias\" = [[0.003, -0.0024, 0.0], [0.003, -0.0024, 0.001]]\n\"replay.align.window_s\" = [3600.0]\n",
        )
        .unwrap();
        assert_eq!(v.len(), 4);
        let names: Vec<&str> = v.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "window_s-3600.0__slot_s-60__bias-1",
                "window_s-3600.0__slot_s-60__bias-2",
                "window_s-3600.0__slot_s-120__bias-1",
                "window_s-3600.0__slot_s-120__bias-2"
            ]
        );
        let s = v[3].resolved.scenario.as_ref().unwrap();
        assert_eq!(s.systems["a"].turntable.slot_s, 120.0);
        assert_eq!(s.systems["b"].turntable.slot_s, 120.0, "the wildcard sets every system");
        assert_eq!(s.systems["a"].errors.gyro.bias, [0.003, -0.0024, 0.001]);
        assert_eq!(s.systems["b"].errors.gyro.bias, [-0.003, -0.0024, 0.0], "B untouched");
        assert_eq!(v[0].resolved.config.replay.align.window_s, 3600.0);
        assert!(v[0].resolved.config.study.sweep.is_empty(), "a variant is no sweep");
        assert_eq!(v[0].numeric, [Some(3600.0), Some(60.0), None]);
        // Zipped: the k-th values together.
        let z = sample("[study]\nsweep_mode = \"zip\"\n[study.sweep]\n\"systems.*.turntable.slot_s\" = [60, 120]\n\"systems.*.turntable.rate_dps\" = [6.0, 10.0]\n").unwrap();
        assert_eq!(
            z.iter().map(|x| x.name.as_str()).collect::<Vec<_>>(),
            ["rate_dps-6.0__slot_s-60", "rate_dps-10.0__slot_s-120"]
        );
        let named = sample("[study]\nsweep_mode = \"zip\"\nsweep_names = [\"base\", \"long slots\"]\n[study.sweep]\n\"systems.*.turntable.slot_s\" = [60, 120]\n").unwrap();
        assert_eq!(named.iter().map(|x| x.name.as_str()).collect::<Vec<_>>(), ["base", "long_slots"]);
        assert!(sample("[study]\nsweep_names = [\"x\"]\n[study.sweep]\n\"systems.*.turntable.slot_s\" = [60, 120]\n")
            .is_err());
        let e = sample("[study]\nsweep_mode = \"zip\"\n[study.sweep]\n\"systems.*.turntable.slot_s\" = [60, 120]\n\"systems.*.turntable.rate_dps\" = [6.0]\n").unwrap_err();
        assert!(e.to_string().contains("one length"), "{e}");
        // A typo, a wrong type, a wildcard matching nothing, an empty list: named.
        for (extra, want) in [
            ("\"systems.a.turntable.slot_ss\" = [60]", "slot_ss"),
            ("\"systems.a.turntable.slot_s\" = [\"x\"]", "slot_s"),
            ("\"systems.*.nope.*.x\" = [1]", "matches no key"),
            ("\"replay.max_dt_s\" = []", "no values"),
            ("\"study.seeds\" = [1, 2]", "cannot be swept"),
            ("\"run.scenario\" = [\"x.toml\"]", "cannot be swept"),
            (
                "\"replay.max_dt_s\" = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n\"replay.bridge_gaps_s\" = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n\"replay.output.period_s\" = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n\"replay.output.phase_s\" = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n\"report.window_h\" = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]",
                "more than 10000 variants",
            ),
        ] {
            let e = sample(&format!("[study.sweep]\n{extra}\n")).unwrap_err().to_string();
            assert!(e.contains(want) && (e.contains("sweep") || e.contains("variant")), "{extra}: {e}");
        }
    }

    #[test]
    fn the_committed_paper_sensitivity_sweep_is_one_change_per_variant() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data");
        let r = crate::pipeline::load(Some(&dir.join("paper-sensitivity.toml")), &[]).unwrap();
        let v = variants(&r).unwrap();
        assert_eq!(v.len(), 10);
        assert_eq!(v[0].name, "baseline");
        assert_eq!(r.config.study.log, Some(crate::pipeline::LogPath::Direct), "the sweep's seeds skip the log");
        let base = v[0].resolved.scenario.as_ref().unwrap();
        let plain = crate::pipeline::load(Some(&dir.join("paper-typical-static.toml")), &[]).unwrap();
        assert_eq!(base, plain.scenario.as_ref().unwrap(), "the baseline is the static study's scenario");
        for x in &v[1..] {
            let s = x.resolved.scenario.as_ref().unwrap();
            let changes = x.values.iter().zip(&v[0].values).filter(|(a, b)| a.1 != b.1).count();
            // The z-bias variants change A's and B's bias together.
            let want = if x.name.starts_with("z-bias") { 2 } else { 1 };
            assert_eq!(changes, want, "{}", x.name);
            assert_ne!(s, base, "{}", x.name);
        }
        let seq = &v[8].resolved.scenario.as_ref().unwrap().systems["b"].turntable;
        assert_eq!(seq.sequence, crate::sim::schedule::Preset::TwoPosition);
    }
}
