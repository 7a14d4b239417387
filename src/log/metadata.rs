//! The log metadata record (`rinspipe`, schema/messages.rs): one typed struct that the
//! simulator writes, ingest reads from the log and records in the manifest, and replay reads
//! from the manifest. The record itself is a string map (MCAP metadata); this module is the
//! one place where its keys are spelled and its values formatted and parsed.

use std::collections::BTreeMap;

use crate::log::System;
use crate::time::TimeScale;

/// What one system's entries say (`<key>.<a|b>`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SystemMetadata {
    /// `imu_rate_hz.<s>`: the nominal IMU rate.
    pub imu_rate_hz: Option<f64>,
    /// `turntable_rate_hz.<s>`: the nominal encoder rate.
    pub turntable_rate_hz: Option<f64>,
    /// `lever_arm_m.<s>`: from the ship reference point, body frame, m (`x,y,z`).
    pub lever_arm_m: Option<[f64; 3]>,
    /// `mounting_rad.<s>`: body ← base mounting as a small rotation vector, rad (`x,y,z`), as
    /// calibrated.
    pub mounting_rad: Option<[f64; 3]>,
}

/// The log metadata. Keys rinspipe does not know are kept verbatim in `other` (metadata
/// records under other names arrive as `<name>.<key>`); numbers are held as numbers, so a
/// manifest records them normalised (`200.0` → `200`), the log keeps its own text.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogMetadata {
    /// `rinspipe.log_format`: version of the log format (schema/messages.rs).
    pub log_format: Option<String>,
    /// `systems`: the systems the log carries (`a,b`).
    pub systems: Option<Vec<System>>,
    /// `time_scale`: the scale of every sensor time.
    pub time_scale: Option<TimeScale>,
    /// Per system, A then B.
    pub system: [SystemMetadata; 2],
    /// `reference_rate_hz`: the nominal rate of the reference fixes.
    pub reference_rate_hz: Option<f64>,
    /// `turntable_axis`: the body axis the tables turn about (`z`).
    pub turntable_axis: Option<String>,
    /// `origin_lat_deg`, `origin_lon_deg`, `origin_height_m`: where the trial starts.
    pub origin_lat_deg: Option<f64>,
    pub origin_lon_deg: Option<f64>,
    pub origin_height_m: Option<f64>,
    /// `trial.<key>`: free text about the trial (generator, scenario, seed, …), key without
    /// the prefix.
    pub trial: BTreeMap<String, String>,
    /// Keys of other producers, verbatim.
    pub other: BTreeMap<String, String>,
}

/// A known key whose value does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("log metadata {key} = {value:?}: {what}")]
pub struct MetadataError {
    pub key: String,
    pub value: String,
    pub what: String,
}

const TRIAL: &str = "trial.";

fn number(key: &str, v: &str, positive: bool) -> Result<f64, String> {
    let x: f64 = v.trim().parse().map_err(|_| "not a number".to_string())?;
    if !x.is_finite() {
        return Err("not finite".into());
    }
    if positive && x <= 0.0 {
        return Err(format!("{key} must be > 0"));
    }
    Ok(x)
}

fn vec3(v: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = v.split(',').collect();
    if parts.len() != 3 {
        return Err("expected three numbers x,y,z".into());
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = number("", p, false)?;
    }
    Ok(out)
}

fn fmt_vec3(v: &[f64; 3]) -> String {
    v.map(|x| x.to_string()).join(",")
}

impl LogMetadata {
    /// One system's entries.
    pub fn of(&self, s: System) -> &SystemMetadata {
        &self.system[s.index()]
    }

    pub fn of_mut(&mut self, s: System) -> &mut SystemMetadata {
        &mut self.system[s.index()]
    }

    /// Parses a record; every known key that does not parse is an error (the first, by key).
    pub fn from_map(map: &BTreeMap<String, String>) -> Result<Self, MetadataError> {
        let (m, errors) = Self::from_map_lenient(map);
        match errors.into_iter().next() {
            Some(e) => Err(e),
            None => Ok(m),
        }
    }

    /// Parses a record, leaving out the known keys that do not parse (returned as errors).
    pub fn from_map_lenient(map: &BTreeMap<String, String>) -> (Self, Vec<MetadataError>) {
        let mut m = LogMetadata::default();
        let mut errors = Vec::new();
        for (k, v) in map {
            if let Err(what) = m.set(k, v) {
                errors.push(MetadataError { key: k.clone(), value: v.clone(), what });
            }
        }
        (m, errors)
    }

    /// Takes one entry.
    fn set(&mut self, k: &str, v: &str) -> Result<(), String> {
        match k {
            "rinspipe.log_format" => self.log_format = Some(v.to_string()),
            "systems" => {
                let s: Option<Vec<System>> = v.split(',').map(|x| System::parse(x.trim())).collect();
                self.systems = Some(s.ok_or("expected system letters a and/or b, comma-separated")?);
            }
            "time_scale" => {
                self.time_scale = Some(TimeScale::parse(v).ok_or("expected utc, gps, tai, relative or unknown")?)
            }
            "reference_rate_hz" => self.reference_rate_hz = Some(number(k, v, true)?),
            "turntable_axis" => self.turntable_axis = Some(v.to_string()),
            "origin_lat_deg" => {
                let lat = number(k, v, false)?;
                if lat.abs() > 90.0 {
                    return Err("a latitude within ±90°".into());
                }
                self.origin_lat_deg = Some(lat)
            }
            "origin_lon_deg" => self.origin_lon_deg = Some(number(k, v, false)?),
            "origin_height_m" => self.origin_height_m = Some(number(k, v, false)?),
            _ => {
                if let Some(t) = k.strip_prefix(TRIAL) {
                    self.trial.insert(t.to_string(), v.to_string());
                    return Ok(());
                }
                let per_system = k.rsplit_once('.').and_then(|(key, s)| Some((key, System::parse(s)?)));
                let Some((key, s)) = per_system.filter(|(_, s)| k.ends_with(s.letter())) else {
                    self.other.insert(k.to_string(), v.to_string());
                    return Ok(());
                };
                let e = self.of_mut(s);
                match key {
                    "imu_rate_hz" => e.imu_rate_hz = Some(number(key, v, true)?),
                    "turntable_rate_hz" => e.turntable_rate_hz = Some(number(key, v, true)?),
                    "lever_arm_m" => e.lever_arm_m = Some(vec3(v)?),
                    "mounting_rad" => e.mounting_rad = Some(vec3(v)?),
                    _ => {
                        self.other.insert(k.to_string(), v.to_string());
                    }
                }
            }
        }
        Ok(())
    }

    /// The record as written (numbers in Rust's shortest round-trip form).
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = self.other.clone();
        let mut put = |k: String, v: Option<String>| {
            if let Some(v) = v {
                m.insert(k, v);
            }
        };
        put("rinspipe.log_format".into(), self.log_format.clone());
        put(
            "systems".into(),
            self.systems.as_ref().map(|s| s.iter().map(|x| x.letter()).collect::<Vec<_>>().join(",")),
        );
        put("time_scale".into(), self.time_scale.map(|t| t.name().to_string()));
        for s in System::ALL {
            let e = self.of(s);
            let l = s.letter();
            put(format!("imu_rate_hz.{l}"), e.imu_rate_hz.map(|x| x.to_string()));
            put(format!("turntable_rate_hz.{l}"), e.turntable_rate_hz.map(|x| x.to_string()));
            put(format!("lever_arm_m.{l}"), e.lever_arm_m.as_ref().map(fmt_vec3));
            put(format!("mounting_rad.{l}"), e.mounting_rad.as_ref().map(fmt_vec3));
        }
        put("reference_rate_hz".into(), self.reference_rate_hz.map(|x| x.to_string()));
        put("turntable_axis".into(), self.turntable_axis.clone());
        put("origin_lat_deg".into(), self.origin_lat_deg.map(|x| x.to_string()));
        put("origin_lon_deg".into(), self.origin_lon_deg.map(|x| x.to_string()));
        put("origin_height_m".into(), self.origin_height_m.map(|x| x.to_string()));
        for (k, v) in &self.trial {
            m.insert(format!("{TRIAL}{k}"), v.clone());
        }
        m
    }
}

impl serde::Serialize for LogMetadata {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_map().serialize(s)
    }
}

impl<'de> serde::Deserialize<'de> for LogMetadata {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let map = BTreeMap::<String, String>::deserialize(d)?;
        LogMetadata::from_map(&map).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(kv: &[(&str, &str)]) -> BTreeMap<String, String> {
        kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    #[test]
    fn a_record_round_trips_and_keeps_foreign_keys() {
        let m = map(&[
            ("rinspipe.log_format", "1"),
            ("systems", "a,b"),
            ("time_scale", "gps"),
            ("imu_rate_hz.a", "200"),
            ("turntable_rate_hz.b", "50"),
            ("lever_arm_m.b", "2,-3,0.5"),
            ("mounting_rad.b", "0.00001,0,-0.000002"),
            ("origin_lat_deg", "30"),
            ("trial.seed", "7"),
            ("vendor.firmware", "4.2"),
            ("other_key.c", "x"),
        ]);
        let md = LogMetadata::from_map(&m).unwrap();
        assert_eq!(md.of(System::A).imu_rate_hz, Some(200.0));
        assert_eq!(md.of(System::B).lever_arm_m, Some([2.0, -3.0, 0.5]));
        assert_eq!(md.of(System::B).mounting_rad, Some([1e-5, 0.0, -2e-6]));
        assert_eq!(md.trial["seed"], "7");
        assert_eq!(md.other["vendor.firmware"], "4.2");
        assert_eq!(md.other["other_key.c"], "x");
        // Rust's shortest round-trip form: 0.00001 is written 0.00001.
        assert_eq!(md.to_map(), m);
    }

    #[test]
    fn a_known_key_that_does_not_parse_is_named() {
        for (k, v) in [
            ("imu_rate_hz.a", "fast"),
            ("imu_rate_hz.b", "0"),
            ("lever_arm_m.a", "1,2"),
            ("mounting_rad.b", "1,2,NaN"),
            ("origin_lat_deg", "91"),
            ("time_scale", "martian"),
            ("systems", "a,c"),
        ] {
            let e = LogMetadata::from_map(&map(&[(k, v)])).unwrap_err();
            assert_eq!(e.key, k);
            assert!(e.to_string().contains(k), "{e}");
            let (lenient, errors) = LogMetadata::from_map_lenient(&map(&[(k, v), ("trial.x", "y")]));
            assert_eq!(errors.len(), 1);
            assert_eq!(lenient.to_map(), map(&[("trial.x", "y")]), "{k}: the bad key is left out");
        }
    }
}
