//! Text IMU formats read into the same tables as MCAP logs:
//! - PSINS compact SIMU format (`.imu`): comment lines `%`, three header rows, then integer
//!   counts `gx gy gz ax ay az` per sample, body frame right-forward-up.
//! - KF-GINS IMU text: `t dθx dθy dθz dvx dvy dvz` (s, rad, m/s), body frame forward-right-down,
//!   converted here to right-forward-up.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use serde::Serialize;

use crate::schema::messages::ImuIncrement;

/// Radians per arcsecond: π / (180·3600).
pub const RAD_PER_ARCSEC: f64 = std::f64::consts::PI / 648_000.0;

#[derive(Debug, thiserror::Error)]
pub enum TextError {
    #[error("{path}: cannot read: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}:{line} (byte {offset}): {what}")]
    Header { path: String, line: u64, offset: u64, what: String },
    #[error("{path}: empty file")]
    Empty { path: String },
}

/// A data line that could not be used.
#[derive(Debug, Clone, PartialEq)]
pub struct TextReject {
    pub line: u64,
    pub byte_offset: u64,
    pub reason: &'static str,
    pub detail: String,
}

/// What a text reader hands its caller, in file order.
pub enum TextEvent {
    Sample(ImuIncrement),
    Reject(TextReject),
}

/// The PSINS header rows.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PsinsHeader {
    /// pitch, roll, yaw (deg; PSINS yaw is counter-clockwise from north) — "maybe inaccurate".
    pub att0_deg: [f64; 3],
    /// VE, VN, VU (m/s).
    pub vel0_enu_mps: [f64; 3],
    pub lat0_deg: f64,
    pub lon0_deg: f64,
    pub h0_m: f64,
    pub t0_s: f64,
    pub ts_ms: f64,
    pub g_mps2: f64,
    /// Gyro scale factors, arcsec per count.
    pub gyro_arcsec_per_count: [f64; 3],
    /// Accelerometer scale factors, µg·s per count.
    pub accel_ugs_per_count: [f64; 3],
    /// The same as rad and m/s per count, as applied.
    pub rad_per_count: [f64; 3],
    pub mps_per_count: [f64; 3],
    pub t0_ns: i64,
    pub ts_ns: i64,
    pub comments: Vec<String>,
}

/// Lines of a text file with their 1-based number and byte offset, read as bytes: a line that
/// is not UTF-8 is damage of that line alone, not of the file.
struct Lines {
    r: BufReader<File>,
    buf: Vec<u8>,
    offset: u64,
    lineno: u64,
}

/// One line: its number, byte offset, text (trimmed; `Err` when it is not UTF-8) and whether a
/// newline ended it (only the last line of a file may lack one: a file cut mid-line).
struct Line<'a> {
    raw: &'a [u8],
    no: u64,
    at: u64,
    text: Result<&'a str, std::str::Utf8Error>,
    terminated: bool,
}

impl<'a> Line<'a> {
    /// A comment (`#` or `%` its first non-blank byte): its damage does not matter.
    fn is_comment(&self, marks: &[u8]) -> bool {
        self.raw.iter().find(|b| !b.is_ascii_whitespace()).is_some_and(|b| marks.contains(b))
    }

    /// The line's text, or why a data line cannot be used.
    fn data(&self) -> Result<&'a str, TextReject> {
        let reject = |reason, detail: String| TextReject { line: self.no, byte_offset: self.at, reason, detail };
        match self.text {
            Err(e) => Err(reject("invalid_utf8", format!("not UTF-8 from byte {} of the line", e.valid_up_to()))),
            Ok(t) if !self.terminated => {
                Err(reject("unterminated_last_line", format!("the file ends inside this line (cut mid-value?): {t:?}")))
            }
            Ok(t) => Ok(t),
        }
    }
}

impl<'a> Line<'a> {
    /// The data line's text, or `None` once its rejection went to `on`.
    fn data_or_reject(&self, on: &mut impl FnMut(TextEvent)) -> Option<&'a str> {
        self.data().map_err(|r| on(TextEvent::Reject(r))).ok()
    }
}

impl Lines {
    fn open(path: &Path) -> std::io::Result<Self> {
        Ok(Self { r: BufReader::with_capacity(1 << 16, File::open(path)?), buf: Vec::new(), offset: 0, lineno: 0 })
    }

    /// The next line; `None` at the end.
    fn next_line(&mut self) -> std::io::Result<Option<Line<'_>>> {
        self.buf.clear();
        let n = self.r.read_until(b'\n', &mut self.buf)?;
        if n == 0 {
            return Ok(None);
        }
        self.lineno += 1;
        let at = self.offset;
        self.offset += n as u64;
        let terminated = self.buf.last() == Some(&b'\n');
        let text = std::str::from_utf8(&self.buf).map(str::trim);
        Ok(Some(Line { raw: &self.buf, no: self.lineno, at, text, terminated }))
    }
}

fn parse_floats(s: &str) -> Option<Vec<f64>> {
    s.split_whitespace().map(|t| t.parse::<f64>().ok()).collect()
}

/// Reads a PSINS `.imu` file; sample k (1-based) is stamped t0 + k·ts and covers (t_{k-1}, t_k].
pub fn read_psins(path: &Path, mut on: impl FnMut(TextEvent)) -> Result<PsinsHeader, TextError> {
    let p = path.display().to_string();
    let io = |source| TextError::Io { path: p.clone(), source };
    let mut lines = Lines::open(path).map_err(io)?;
    let mut comments = Vec::new();
    // Each header row's numbers with its line number and byte offset (errors name the row).
    let mut header: Vec<(Vec<f64>, u64, u64)> = Vec::new();
    let mut hdr: Option<PsinsHeader> = None;
    let mut k: i64 = 0;
    while let Some(line) = lines.next_line().map_err(io)? {
        let (lineno, at) = (line.no, line.at);
        if line.text.is_ok_and(str::is_empty) {
            continue;
        }
        if hdr.is_none() && line.is_comment(b"%") {
            let c = String::from_utf8_lossy(line.raw);
            comments.push(c.trim().trim_start_matches('%').trim().to_string());
            continue;
        }
        let Some(h) = hdr.as_ref() else {
            let header_line = |what: String| TextError::Header { path: p.clone(), line: lineno, offset: at, what };
            let t =
                line.data().map_err(|r| header_line(format!("PSINS header row {}: {}", header.len() + 1, r.detail)))?;
            let v = parse_floats(t).filter(|v| v.len() == 6).ok_or_else(|| TextError::Header {
                path: p.clone(),
                line: lineno,
                offset: at,
                what: format!("PSINS header row {} must hold 6 numbers, found {t:?}", header.len() + 1),
            })?;
            header.push((v, lineno, at));
            if header.len() == 3 {
                hdr = Some(psins_header(&p, &header, std::mem::take(&mut comments))?);
            }
            continue;
        };
        k += 1;
        let Some(t) = line.data_or_reject(&mut on) else { continue };
        let mut counts = [0i64; 6];
        let mut bad = None;
        let mut cols = 0;
        for (i, tok) in t.split_whitespace().enumerate() {
            cols += 1;
            if i < 6 {
                match tok.parse::<i64>() {
                    Ok(c) if c.unsigned_abs() < (1u64 << 53) => counts[i] = c,
                    _ => bad = Some(format!("column {} is {tok:?}, not an integer count", i + 1)),
                }
            }
        }
        if bad.is_none() && cols != 6 {
            bad = Some(format!("{cols} columns, expected 6 (gx gy gz ax ay az)"));
        }
        if let Some(detail) = bad {
            on(TextEvent::Reject(TextReject { line: lineno, byte_offset: at, reason: "parse_error", detail }));
            continue;
        }
        let Some(t_ns) = k.checked_mul(h.ts_ns).and_then(|x| x.checked_add(h.t0_ns)) else {
            let detail = format!("sample {k}'s time t0 + {k}·ts overflows 64-bit nanoseconds");
            on(TextEvent::Reject(TextReject { line: lineno, byte_offset: at, reason: "parse_error", detail }));
            continue;
        };
        let c = counts.map(|c| c as f64);
        on(TextEvent::Sample(ImuIncrement {
            t_ns,
            seq: k as u64,
            dtheta_rad: [c[0] * h.rad_per_count[0], c[1] * h.rad_per_count[1], c[2] * h.rad_per_count[2]],
            dv_mps: [c[3] * h.mps_per_count[0], c[4] * h.mps_per_count[1], c[5] * h.mps_per_count[2]],
            status: 0,
        }));
    }
    let (offset, lineno) = (lines.offset, lines.lineno);
    hdr.ok_or_else(|| {
        if offset == 0 {
            TextError::Empty { path: p.clone() }
        } else {
            TextError::Header {
                path: p.clone(),
                line: lineno,
                offset,
                what: "file ends before the 3 PSINS header rows".into(),
            }
        }
    })
}

fn psins_header(p: &str, h: &[(Vec<f64>, u64, u64)], comments: Vec<String>) -> Result<PsinsHeader, TextError> {
    // Every check below is of the second row (t0, interval).
    let bad = |what: String| TextError::Header { path: p.to_string(), line: h[1].1, offset: h[1].2, what };
    let (r1, r2, r3) = (&h[0].0, &h[1].0, &h[2].0);
    let ts_ms = r2[4];
    if !(ts_ms.is_finite() && ts_ms > 0.0) {
        return Err(bad(format!("sampling interval {ts_ms} ms is not positive")));
    }
    let g = r2[5];
    let t0_ns = (r2[3] * 1e9).round();
    let ts_ns = (ts_ms * 1e6).round();
    if (ts_ns - ts_ms * 1e6).abs() > 1e-3 {
        return Err(bad(format!("sampling interval {ts_ms} ms is not a whole number of ns")));
    }
    // Sample times t0 + k·ts are i64 ns: t0 within ±100 years, ts at most a day, so a file of
    // any length that fits on a disk stays far from overflow (each stamp is checked anyway).
    const T0_MAX_NS: f64 = 100.0 * 365.25 * 86_400.0 * 1e9;
    if !(t0_ns.is_finite() && t0_ns.abs() <= T0_MAX_NS) {
        return Err(bad(format!("start time {} s is beyond ±100 years", r2[3])));
    }
    if ts_ns > 86_400.0 * 1e9 {
        return Err(bad(format!("sampling interval {ts_ms} ms is over a day")));
    }
    let gf = [r3[0], r3[1], r3[2]];
    let af = [r3[3], r3[4], r3[5]];
    Ok(PsinsHeader {
        att0_deg: [r1[0], r1[1], r1[2]],
        vel0_enu_mps: [r1[3], r1[4], r1[5]],
        lat0_deg: r2[0],
        lon0_deg: r2[1],
        h0_m: r2[2],
        t0_s: r2[3],
        ts_ms,
        g_mps2: g,
        gyro_arcsec_per_count: gf,
        accel_ugs_per_count: af,
        rad_per_count: gf.map(|x| x * RAD_PER_ARCSEC),
        // µg·s per count × g: PSINS scales accelerometer counts by its header g.
        mps_per_count: af.map(|x| x * 1e-6 * g),
        t0_ns: t0_ns as i64,
        ts_ns: ts_ns as i64,
        comments,
    })
}

/// Parses a decimal number of seconds into integer nanoseconds without going through f64.
pub fn parse_seconds_ns(s: &str) -> Option<i64> {
    let (neg, s) = match s.strip_prefix('-') {
        Some(r) => (true, r),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.bytes().all(|b| b.is_ascii_digit()) || !frac.bytes().all(|b| b.is_ascii_digit()) || frac.len() > 9 {
        return None;
    }
    let i: i64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut f: i64 = if frac.is_empty() { 0 } else { frac.parse().ok()? };
    for _ in frac.len()..9 {
        f *= 10;
    }
    let ns = i.checked_mul(1_000_000_000)?.checked_add(f)?;
    Some(if neg { -ns } else { ns })
}

/// Reads KF-GINS IMU text (`t dθx dθy dθz dvx dvy dvz`, FRD) into RFU increments.
/// Returns the number of data lines.
pub fn read_kfgins(path: &Path, mut on: impl FnMut(TextEvent)) -> Result<u64, TextError> {
    let p = path.display().to_string();
    let io = |source| TextError::Io { path: p.clone(), source };
    let mut lines = Lines::open(path).map_err(io)?;
    let mut k = 0u64;
    while let Some(line) = lines.next_line().map_err(io)? {
        let (lineno, at) = (line.no, line.at);
        if line.text.is_ok_and(str::is_empty) || line.is_comment(b"#%") {
            continue;
        }
        k += 1;
        let Some(t) = line.data_or_reject(&mut on) else { continue };
        let toks: Vec<&str> = t.split(|c: char| c.is_whitespace() || c == ',').filter(|s| !s.is_empty()).collect();
        let reject = |detail: String| {
            TextEvent::Reject(TextReject { line: lineno, byte_offset: at, reason: "parse_error", detail })
        };
        if toks.len() != 7 {
            on(reject(format!("{} columns, expected 7 (t dθx dθy dθz dvx dvy dvz)", toks.len())));
            continue;
        }
        let Some(t_ns) = parse_seconds_ns(toks[0]) else {
            on(reject(format!("time {:?} is not a decimal number of seconds (≤ 9 decimals)", toks[0])));
            continue;
        };
        let vals: Option<Vec<f64>> = toks[1..].iter().map(|s| s.parse::<f64>().ok()).collect();
        let Some(v) = vals else {
            on(reject("a value is not a number".into()));
            continue;
        };
        // FRD → RFU: x_rfu = y_frd, y_rfu = x_frd, z_rfu = −z_frd.
        on(TextEvent::Sample(ImuIncrement {
            t_ns,
            seq: k,
            dtheta_rad: [v[1], v[0], -v[2]],
            dv_mps: [v[4], v[3], -v[5]],
            status: 0,
        }));
    }
    if lines.offset == 0 {
        return Err(TextError::Empty { path: p });
    }
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn seconds_parse_exactly() {
        assert_eq!(parse_seconds_ns("1000.010"), Some(1_000_010_000_000));
        assert_eq!(parse_seconds_ns("0.000000001"), Some(1));
        assert_eq!(parse_seconds_ns("-1.5"), Some(-1_500_000_000));
        assert_eq!(parse_seconds_ns("12"), Some(12_000_000_000));
        assert_eq!(parse_seconds_ns("1.0000000001"), None);
        assert_eq!(parse_seconds_ns("1e3"), None);
        assert_eq!(parse_seconds_ns(""), None);
    }

    #[test]
    fn kfgins_frd_becomes_rfu_and_bad_lines_are_rejected() {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        writeln!(f, "# t dtheta dv").unwrap();
        writeln!(f, "1000.01 1e-5 2e-5 3e-5 0.1 0.2 -0.098").unwrap();
        writeln!(f, "1000.02 1e-5 2e-5").unwrap();
        f.flush().unwrap();
        let mut ev = Vec::new();
        read_kfgins(f.path(), |e| ev.push(e)).unwrap();
        assert_eq!(ev.len(), 2);
        let TextEvent::Sample(s) = &ev[0] else { panic!() };
        assert_eq!(s.t_ns, 1_000_010_000_000);
        assert_eq!(s.dtheta_rad, [2e-5, 1e-5, -3e-5]);
        assert_eq!(s.dv_mps, [0.2, 0.1, 0.098]);
        let TextEvent::Reject(r) = &ev[1] else { panic!() };
        assert_eq!((r.line, r.byte_offset, r.reason), (3, 52, "parse_error"));
    }

    #[test]
    fn kfgins_damage_is_per_line_and_a_cut_last_line_is_rejected() {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(b"# caf\xe9 comment in Latin-1\n").unwrap();
        f.write_all(b"1000.01 1e-5 2e-5 3e-5 0.1 0.2 -0.098\n").unwrap();
        f.write_all(b"1000.02 1e-5 2\xff-5 3e-5 0.1 0.2 -0.098\n").unwrap();
        f.write_all(b"1000.03 1e-5 2e-5 3e-5 0.1 0.2 -0.098\n").unwrap();
        f.write_all(b"1000.04 1e-5 2e-5 3e-5 0.1 0.2 -0.0").unwrap();
        f.flush().unwrap();
        let mut ev = Vec::new();
        assert_eq!(read_kfgins(f.path(), |e| ev.push(e)).unwrap(), 4);
        let kinds: Vec<_> = ev
            .iter()
            .map(|e| match e {
                TextEvent::Sample(s) => format!("sample {}", s.t_ns),
                TextEvent::Reject(r) => format!("{} line {} at {}", r.reason, r.line, r.byte_offset),
            })
            .collect();
        assert_eq!(
            kinds,
            [
                "sample 1000010000000",
                "invalid_utf8 line 3 at 64",
                "sample 1000030000000",
                "unterminated_last_line line 5 at 140"
            ]
        );
    }

    #[test]
    fn psins_headers_with_times_that_would_overflow_are_refused_naming_the_line() {
        for (row2, what) in [
            ("34.0 108.0 380.0 1e10 10 9.78", "beyond ±100 years"),
            ("34.0 108.0 380.0 0 1e15 9.78", "over a day"),
            ("34.0 108.0 380.0 -1e300 10 9.78", "beyond ±100 years"),
        ] {
            let mut f = tempfile::NamedTempFile::new().unwrap();
            writeln!(f, "0 0 0 0 0 0\n{row2}\n0.1 0.1 0.1 125 125 125\n1 2 3 4 5 6").unwrap();
            f.flush().unwrap();
            let e = read_psins(f.path(), |_| {}).unwrap_err().to_string();
            assert!(e.contains(":2 (byte 12)") && e.contains(what), "the header row that holds the value: {e}");
        }
    }
}
