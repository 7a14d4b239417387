//! The real laser-gyro log of ../shared/data/psins-lasergyro: ingest of the PSINS `.imu` text.

use rinspipe::ingest::IngestOptions;

use crate::util::*;

/// The file's integer counts, read independently of the library.
fn counts() -> Vec<[i64; 6]> {
    let text = std::fs::read_to_string(shared_data().join("psins-lasergyro/lasergyro.imu")).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('%') && !l.trim().is_empty()).collect();
    rows[3..]
        .iter()
        .map(|l| {
            let v: Vec<i64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3], v[4], v[5]]
        })
        .collect()
}

/// Neumaier-compensated sum.
fn sum(v: &[f64]) -> f64 {
    let (mut s, mut c) = (0.0f64, 0.0f64);
    for &x in v {
        let t = s + x;
        c += if s.abs() >= x.abs() { (s - t) + x } else { (x - t) + s };
        s = t;
    }
    s + c
}

#[test]
fn lasergyro_ingests_all_rows_with_exact_increments() {
    let path = shared_data().join("psins-lasergyro/lasergyro.imu");
    let (r, d) = ingest_with(&[path], &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    assert_eq!(r.inputs[0].sha256, "5de921e75f690c91ce6b7d3e811e547e050c4f1d000f648f537a59521206ba4d");
    let b = read_table(&d.path().join("imu_a.parquet"));
    let c = counts();
    assert_eq!(c.len(), 184_718);
    assert_eq!(rows(&b), 184_718);
    // Scale factors of the header: 0.1″ per count; 125 µg·s per count × the header's g.
    let s_g = 0.1 * (std::f64::consts::PI / 648_000.0);
    let s_a = 125.0e-6 * 9.780327;
    let cols = ["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps", "dv_z_mps"];
    for (j, name) in cols.iter().enumerate() {
        let v = col_f64(&b, name);
        let s = if j < 3 { s_g } else { s_a };
        let mut total_counts = 0i64;
        let mut total_back = 0i64;
        for (i, x) in v.iter().enumerate() {
            assert_eq!(x.to_bits(), (c[i][j] as f64 * s).to_bits(), "{name} row {i}");
            total_counts += c[i][j];
            total_back += (x / s).round() as i64;
        }
        // The sum of the increments is the sum of the counts times the scale factor, exactly
        // in counts and to rounding in floating point.
        assert_eq!(total_back, total_counts, "{name}");
        let fsum = sum(&v);
        let want = total_counts as f64 * s;
        assert!((fsum - want).abs() <= 4.0 * f64::EPSILON * want.abs().max(s), "{name}: {fsum} vs {want}");
        eprintln!("{name}: Σcounts = {total_counts}, Σ = {fsum:.15e} (counts × scale {want:.15e})");
    }
    let t = col_i64(&b, "t_ns");
    assert_eq!((t[0], t[184_717]), (10_000_000, 1_847_180_000_000));
    assert!(t.windows(2).all(|w| w[1] - w[0] == 10_000_000));
    assert_eq!(r.time_scale.name(), "relative");
    let hdr = r.psins_header.as_ref().unwrap();
    assert_eq!((hdr.lat0_deg, hdr.lon0_deg, hdr.h0_m), (34.246048, 108.909664, 380.0));
    // Static check: mean specific force 9.7955 m/s² against normal gravity at 34.25°N, 380 m.
    let g = &r.streams[0].values["gravity"];
    let f = g["mean_static_f_mps2"].as_f64().unwrap();
    assert!((f - 9.7955).abs() < 5e-4, "{f}");
    assert_eq!(g["windows_over_tolerance"].as_u64(), Some(0));
    assert!(r.streams[0].flag_counts.is_empty(), "{:?}", r.streams[0].flag_counts);
}

#[test]
fn kfgins_text_of_the_same_log_matches_the_psins_ingest() {
    // Write the FRD text the reference programs were given (README formula), ingest it, and
    // compare with the PSINS ingest in the RFU frame.
    use std::io::Write;
    let c = counts();
    let s_g = 0.1 * (std::f64::consts::PI / 648_000.0);
    let s_a = 125.0e-6 * 9.780327;
    let mut f = tempfile::Builder::new().suffix(".txt").tempfile().unwrap();
    for (k, r) in c.iter().enumerate().take(5000) {
        let (g, a) = (r.map(|x| x as f64 * s_g), r.map(|x| x as f64 * s_a));
        // FRD: x = y_rfu, y = x_rfu, z = −z_rfu.
        writeln!(
            f,
            "{:.3} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e}",
            1000.0 + 0.01 * (k + 1) as f64,
            g[1],
            g[0],
            -g[2],
            a[4],
            a[3],
            -a[5]
        )
        .unwrap();
    }
    f.flush().unwrap();
    let (r, d) = ingest_with(&[f.path().to_path_buf()], &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    assert_eq!(r.inputs[0].format, "kf-gins");
    let b = read_table(&d.path().join("imu_a.parquet"));
    assert_eq!(rows(&b), 5000);
    let t = col_i64(&b, "t_ns");
    assert_eq!(t[0], 1_000_010_000_000, "seconds parsed exactly into ns");
    let dz = col_f64(&b, "dtheta_z_rad");
    let ax = col_f64(&b, "dv_x_mps");
    for k in 0..5000 {
        assert!((dz[k] - c[k][2] as f64 * s_g).abs() <= 1e-12 * s_g.max(dz[k].abs()), "row {k}");
        assert!((ax[k] - c[k][3] as f64 * s_a).abs() <= 1e-12 * s_a.max(ax[k].abs()), "row {k}");
    }
}

#[test]
fn a_damaged_text_line_is_rejected_alone_and_a_cut_last_line_is_not_taken() {
    // The real log with one byte of a data line replaced by an invalid UTF-8 byte and the file
    // cut in the middle of its last number (a recorder that died mid-line).
    let mut bytes = std::fs::read(shared_data().join("psins-lasergyro/lasergyro.imu")).unwrap();
    let starts: Vec<usize> =
        std::iter::once(0).chain(bytes.iter().enumerate().filter(|(_, &b)| b == b'\n').map(|(i, _)| i + 1)).collect();
    // Line 1001 (1-based) is a data line well after the header.
    let (line, at) = (1001u64, starts[1000]);
    bytes[at + 2] = 0xff;
    let last = starts[starts.len() - 2];
    let cut = last + (bytes.len() - 1 - last) / 2;
    bytes.truncate(cut);
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("damaged.imu");
    std::fs::write(&path, &bytes).unwrap();
    let (r, out) = ingest_with(&[path], &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 3, "something seen was not decoded: {:?}", r.losses);
    let b = read_table(&out.path().join("imu_a.parquet"));
    assert_eq!(rows(&b), 184_718 - 2, "only the two damaged lines are missing");
    let rej = read_table(&out.path().join("rejected.parquet"));
    let reasons = col_str(&rej, "reason");
    assert_eq!(reasons, ["invalid_utf8", "unterminated_last_line"]);
    let offsets = col_i64(&rej, "byte_offset");
    assert_eq!(offsets, [at as i64, last as i64]);
    assert!(col_str(&rej, "detail")[0].starts_with(&format!("line {line}:")), "{:?}", col_str(&rej, "detail"));
    // The samples keep their stamps: the lines after the damaged one are where they were.
    let t = col_i64(&b, "t_ns");
    let k = t.windows(2).position(|w| w[1] - w[0] != 10_000_000).expect("a hole where the line was");
    assert_eq!(t[k + 1] - t[k], 20_000_000);
    assert_eq!(t[k + 1..].windows(2).filter(|w| w[1] - w[0] != 10_000_000).count(), 0);
}
