//! The navigation core on the real laser-gyro log against three public programs' pure-INS
//! outputs on identical input (../shared/data/psins-lasergyro/reference_pure_ins), through the
//! command line with the shipped settings `sample-data/psins-lasergyro.toml`.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::*;

struct RefRow {
    t_ns: i64,
    lat: f64,
    lon: f64,
    h: f64,
    v_ned: [f64; 3],
    rph: [f64; 3],
}

fn reference(program: &str) -> Vec<RefRow> {
    let p = shared_data().join(format!("psins-lasergyro/reference_pure_ins/{program}_pureins_10hz.nav"));
    std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            // The programs stamp sample k at 1000 + 0.01·k s; our dataset at k × 10 ms.
            RefRow {
                t_ns: ((v[1] - 1000.0) * 1e9).round() as i64,
                lat: v[2],
                lon: v[3],
                h: v[4],
                v_ned: [v[5], v[6], v[7]],
                rph: [v[8], v[9], v[10]],
            }
        })
        .collect()
}

fn bin(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_rinspipe")).arg("--no-progress").args(args).output().unwrap();
    assert!(o.status.success(), "rinspipe {args:?}: {}", String::from_utf8_lossy(&o.stderr));
}

/// Ingest once per test binary run, shared by the cases.
fn dataset() -> PathBuf {
    static DIR: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        let ds = d.path().join("lasergyro");
        let imu = shared_data().join("psins-lasergyro/lasergyro.imu");
        bin(&["ingest", imu.to_str().unwrap(), "--out", ds.to_str().unwrap()]);
        (d, ds)
    })
    .1
    .clone()
}

struct Diff {
    epochs: usize,
    max_horiz_m: f64,
    max_att_arcsec: f64,
    max_vel_mps: f64,
}

fn replay_and_compare(gravity: &str, program: &str, out_dir: &Path) -> Diff {
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/psins-lasergyro.toml");
    let nav = out_dir.join(format!("nav-{gravity}.parquet"));
    if !nav.exists() {
        bin(&[
            "replay",
            dataset().to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--gravity",
            gravity,
            "--out",
            nav.to_str().unwrap(),
        ]);
    }
    let b = read_table(&nav);
    let t = col_i64(&b, "t_ns");
    let (lat, lon, h) = (col_f64(&b, "lat_deg"), col_f64(&b, "lon_deg"), col_f64(&b, "height_m"));
    let (ve, vn) = (col_f64(&b, "v_east_mps"), col_f64(&b, "v_north_mps"));
    let (r, p, y) = (col_f64(&b, "roll_deg"), col_f64(&b, "pitch_deg"), col_f64(&b, "heading_deg"));
    let earth = rinspipe::nav::earth::EarthModel::default();
    let refs = reference(program);
    assert_eq!(refs.len(), t.len(), "one output row per reference epoch");
    let mut d = Diff { epochs: 0, max_horiz_m: 0.0, max_att_arcsec: 0.0, max_vel_mps: 0.0 };
    for (i, rr) in refs.iter().enumerate() {
        assert_eq!(t[i], rr.t_ns, "epoch {i}");
        let (rm, rn) = earth.radii(rr.lat.to_radians().sin());
        let dn = (lat[i] - rr.lat).to_radians() * (rm + rr.h);
        let de = (lon[i] - rr.lon).to_radians() * (rn + rr.h) * rr.lat.to_radians().cos();
        d.max_horiz_m = d.max_horiz_m.max(dn.hypot(de));
        let dy = (y[i] - rr.rph[2] + 540.0).rem_euclid(360.0) - 180.0;
        let att = (r[i] - rr.rph[0]).abs().max((p[i] - rr.rph[1]).abs()).max(dy.abs()) * 3600.0;
        d.max_att_arcsec = d.max_att_arcsec.max(att);
        d.max_vel_mps = d.max_vel_mps.max((vn[i] - rr.v_ned[0]).abs().max((ve[i] - rr.v_ned[1]).abs()));
        d.epochs += 1;
        let _ = h[i];
    }
    eprintln!(
        "gravity {gravity:<18} vs {program:<6}: {} epochs, max horizontal {:.4} m, max attitude {:.5}″, max horizontal velocity {:.5} m/s",
        d.epochs, d.max_horiz_m, d.max_att_arcsec, d.max_vel_mps
    );
    d
}

fn out_dir() -> PathBuf {
    let d = dataset().parent().unwrap().join("nav");
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn default_replay_agrees_with_pyins_and_psins_to_a_metre_and_all_three_to_0_1_arcsec() {
    let o = out_dir();
    for program in ["pyins", "psins", "kfgins"] {
        let d = replay_and_compare("wgs84", program, &o);
        assert_eq!(d.epochs, 18_472);
        if program != "kfgins" {
            assert!(d.max_horiz_m < 1.0, "{program}: {:.3} m", d.max_horiz_m);
        }
        assert!(d.max_att_arcsec < 0.1, "{program}: {:.4}″", d.max_att_arcsec);
    }
}

#[test]
fn on_equal_terms_each_program_is_matched_to_centimetres() {
    let o = out_dir();
    // The acceptance bound is 0.1 m for KF-GINS; with each program's gravity formula the
    // agreement is far tighter, which shows the remaining differences are the Earth models.
    let d = replay_and_compare("kf-gins", "kfgins", &o);
    assert!(d.max_horiz_m < 0.1 && d.max_att_arcsec < 0.01, "KF-GINS: {:.4} m {:.5}″", d.max_horiz_m, d.max_att_arcsec);
    let d = replay_and_compare("psins", "psins", &o);
    assert!(d.max_horiz_m < 0.1 && d.max_att_arcsec < 0.01, "PSINS: {:.4} m", d.max_horiz_m);
    let d = replay_and_compare("somigliana-linear", "pyins", &o);
    assert!(d.max_horiz_m < 0.1 && d.max_att_arcsec < 0.01, "pyins: {:.4} m", d.max_horiz_m);
}
