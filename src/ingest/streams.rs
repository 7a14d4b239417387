//! Per-stream pipeline: reorder buffer → QC → column builders → Parquet writer thread.

use std::path::Path;

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;

use crate::dataset::columns::{batch_in, f64_vec, i64_vec, opt_f64_vec, opt_i64_vec, u32_vec, utc_us_vec, Named};
use crate::dataset::spool::{spool_name, SpoolBlock, SpoolWriter};
use crate::dataset::{DatasetError, TableWriter};
use crate::log::Stream;
use crate::qc::report::{LagStats, StreamReport};
use crate::qc::series::{median_dt_ns, SeriesCounts, SeriesQc};
use crate::qc::values::{check_nav, ImuChecks, ImuLimits, NavCounts, TurntableChecks, TurntableLimits};
use crate::qc::{clock::ClockOffsetEstimator, event, flags, EventLog};
use crate::schema::messages::{ImuIncrement, NavState, TurntableAngle};
use crate::schema::tables::{TableDef, IMU_TABLE, REFERENCE_TABLE, TURNTABLE_TABLE};
use crate::time::TimeScale;

/// Rows per Arrow batch handed to a writer thread.
pub const BATCH_ROWS: usize = 1 << 16;

/// A decoded row with what ingest knows about it.
#[derive(Debug, Clone, Copy)]
pub struct Row<M> {
    pub m: M,
    pub log_time_ns: Option<i64>,
    pub flags: u32,
}

/// Settings every stream needs when it starts emitting rows.
pub struct Setup<'a> {
    pub imu: &'a ImuLimits,
    pub turntable: &'a TurntableLimits,
    pub gravity_at: &'a Result<(f64, f64, String), String>,
    pub segment_gap_samples: u64,
}

/// Shared sinks of the per-row checks.
pub struct Ctx<'a> {
    pub events: &'a mut EventLog,
    pub clock: &'a mut ClockOffsetEstimator,
    pub time_scale: TimeScale,
}

/// What differs between the three message kinds.
pub trait Kind: Copy + Sized {
    type Checks;
    type Cols: Default;
    fn t_ns(&self) -> i64;
    fn seq(&self) -> u64;
    fn same_payload(&self, o: &Self) -> bool;
    fn checks(stream: &str, s: &Setup<'_>, nominal_dt_ns: i64) -> Self::Checks;
    fn check(&self, c: &mut Self::Checks, ev: &mut EventLog) -> u32;
    fn finish_checks(_c: &mut Self::Checks, _ev: &mut EventLog) {}
    fn checks_json(c: &Self::Checks) -> serde_json::Value;
    fn push(cols: &mut Self::Cols, r: &Row<Self>, utc_us: Option<i64>);
    fn len(cols: &Self::Cols) -> usize;
    fn take(cols: &mut Self::Cols, schema: &SchemaRef) -> RecordBatch;
    /// The IMU increment, for the clock-offset estimator.
    fn imu(&self) -> Option<&ImuIncrement> {
        None
    }
}

/// The batch of a sensor table. The columns are named against the table definition, so a
/// writer that put two in the wrong order fails here, on the first batch of every test.
fn batch(def: &TableDef, schema: &SchemaRef, cols: Vec<Named>) -> RecordBatch {
    batch_in(def, schema, cols).unwrap_or_else(|e| panic!("ingest's column writer is out of step with its table: {e}"))
}

#[derive(Default)]
pub struct Common {
    t: Vec<i64>,
    utc: Vec<Option<i64>>,
    log: Vec<Option<i64>>,
    seq: Vec<i64>,
    status: Vec<u32>,
    flags: Vec<u32>,
}

impl Common {
    fn push(&mut self, t: i64, utc: Option<i64>, log: Option<i64>, seq: u64, status: u32, flags: u32) {
        self.t.push(t);
        self.utc.push(utc);
        self.log.push(log);
        self.seq.push(seq as i64);
        self.status.push(status);
        self.flags.push(flags);
    }
    /// The leading columns, and `status` and `qc_flags`, which close every sensor table; the
    /// next batch's columns start at its full size (growing them by doubling copied each row
    /// once more).
    fn take(&mut self) -> (Vec<Named>, Named, Named) {
        let n = BATCH_ROWS;
        let next = Common {
            t: Vec::with_capacity(n),
            utc: Vec::with_capacity(n),
            log: Vec::with_capacity(n),
            seq: Vec::with_capacity(n),
            status: Vec::with_capacity(n),
            flags: Vec::with_capacity(n),
        };
        let c = std::mem::replace(self, next);
        let lead = vec![
            ("t_ns", i64_vec(c.t)),
            ("time_utc", utc_us_vec(c.utc)),
            ("log_time_ns", opt_i64_vec(c.log)),
            ("seq", i64_vec(c.seq)),
        ];
        (lead, ("status", u32_vec(c.status)), ("qc_flags", u32_vec(c.flags)))
    }
}

#[derive(Default)]
pub struct ImuCols {
    c: Common,
    v: [Vec<f64>; 6],
}

impl Kind for ImuIncrement {
    type Checks = ImuChecks;
    type Cols = ImuCols;
    fn t_ns(&self) -> i64 {
        self.t_ns
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn imu(&self) -> Option<&ImuIncrement> {
        Some(self)
    }
    fn same_payload(&self, o: &Self) -> bool {
        bits_eq(&self.dtheta_rad, &o.dtheta_rad) && bits_eq(&self.dv_mps, &o.dv_mps) && self.status == o.status
    }
    fn checks(stream: &str, s: &Setup<'_>, nominal_dt_ns: i64) -> ImuChecks {
        ImuChecks::new(stream, s.imu.clone(), nominal_dt_ns, s.gravity_at.clone())
    }
    fn check(&self, c: &mut ImuChecks, ev: &mut EventLog) -> u32 {
        c.check(self, ev)
    }
    fn finish_checks(c: &mut ImuChecks, ev: &mut EventLog) {
        c.finish(ev)
    }
    fn checks_json(c: &ImuChecks) -> serde_json::Value {
        serde_json::to_value(&c.counts).unwrap_or_default()
    }
    fn push(cols: &mut ImuCols, r: &Row<Self>, utc: Option<i64>) {
        let m = &r.m;
        cols.c.push(m.t_ns, utc, r.log_time_ns, m.seq, m.status, r.flags);
        for i in 0..3 {
            cols.v[i].push(m.dtheta_rad[i]);
            cols.v[3 + i].push(m.dv_mps[i]);
        }
    }
    fn len(cols: &ImuCols) -> usize {
        cols.c.t.len()
    }
    fn take(cols: &mut ImuCols, schema: &SchemaRef) -> RecordBatch {
        const NAMES: [&str; 6] = ["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps", "dv_z_mps"];
        let (mut a, status, fl) = cols.c.take();
        for (name, v) in NAMES.into_iter().zip(&mut cols.v) {
            a.push((name, f64_vec(std::mem::replace(v, Vec::with_capacity(BATCH_ROWS)))));
        }
        a.push(status);
        a.push(fl);
        batch(&IMU_TABLE, schema, a)
    }
}

#[derive(Default)]
pub struct TurntableCols {
    c: Common,
    angle: Vec<f64>,
    rate: Vec<Option<f64>>,
    cmd: Vec<Option<f64>>,
}

impl Kind for TurntableAngle {
    type Checks = TurntableChecks;
    type Cols = TurntableCols;
    fn t_ns(&self) -> i64 {
        self.t_ns
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn same_payload(&self, o: &Self) -> bool {
        bits_eq(
            &[self.angle_rad, self.rate_radps, self.commanded_angle_rad],
            &[o.angle_rad, o.rate_radps, o.commanded_angle_rad],
        ) && self.status == o.status
    }
    fn checks(stream: &str, s: &Setup<'_>, _nominal_dt_ns: i64) -> TurntableChecks {
        TurntableChecks::new(stream, s.turntable.clone())
    }
    fn check(&self, c: &mut TurntableChecks, ev: &mut EventLog) -> u32 {
        c.check(self, ev)
    }
    fn checks_json(c: &TurntableChecks) -> serde_json::Value {
        serde_json::to_value(&c.counts).unwrap_or_default()
    }
    fn push(cols: &mut TurntableCols, r: &Row<Self>, utc: Option<i64>) {
        use crate::schema::messages::turntable_status::{COMMANDED_VALID, RATE_VALID};
        let m = &r.m;
        cols.c.push(m.t_ns, utc, r.log_time_ns, m.seq, m.status, r.flags);
        cols.angle.push(m.angle_rad);
        cols.rate.push((m.status & RATE_VALID != 0).then_some(m.rate_radps));
        cols.cmd.push((m.status & COMMANDED_VALID != 0).then_some(m.commanded_angle_rad));
    }
    fn len(cols: &TurntableCols) -> usize {
        cols.c.t.len()
    }
    fn take(cols: &mut TurntableCols, schema: &SchemaRef) -> RecordBatch {
        let (mut a, status, fl) = cols.c.take();
        a.push(("turntable_angle_rad", f64_vec(std::mem::take(&mut cols.angle))));
        a.push(("turntable_rate_radps", opt_f64_vec(std::mem::take(&mut cols.rate))));
        a.push(("commanded_angle_rad", opt_f64_vec(std::mem::take(&mut cols.cmd))));
        a.push(status);
        a.push(fl);
        batch(&TURNTABLE_TABLE, schema, a)
    }
}

#[derive(Default)]
pub struct NavCols {
    c: Common,
    pos: [Vec<f64>; 3],
    opt: [Vec<Option<f64>>; 8],
    quality: Vec<u32>,
}

pub struct NavChecks {
    stream: String,
    counts: NavCounts,
}

impl Kind for NavState {
    type Checks = NavChecks;
    type Cols = NavCols;
    fn t_ns(&self) -> i64 {
        self.t_ns
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn same_payload(&self, o: &Self) -> bool {
        let a = [
            self.lat_deg,
            self.lon_deg,
            self.height_m,
            self.v_enu_mps[0],
            self.v_enu_mps[1],
            self.v_enu_mps[2],
            self.heading_deg,
        ];
        let b = [o.lat_deg, o.lon_deg, o.height_m, o.v_enu_mps[0], o.v_enu_mps[1], o.v_enu_mps[2], o.heading_deg];
        bits_eq(&a, &b) && self.status == o.status && self.quality == o.quality
    }
    fn checks(stream: &str, _s: &Setup<'_>, _nominal_dt_ns: i64) -> NavChecks {
        NavChecks { stream: stream.to_string(), counts: NavCounts::default() }
    }
    fn check(&self, c: &mut NavChecks, ev: &mut EventLog) -> u32 {
        check_nav(&c.stream, self, &mut c.counts, ev)
    }
    fn checks_json(c: &NavChecks) -> serde_json::Value {
        serde_json::to_value(&c.counts).unwrap_or_default()
    }
    fn push(cols: &mut NavCols, r: &Row<Self>, utc: Option<i64>) {
        use crate::schema::messages::nav_status::{ATTITUDE_VALID, STD_VALID, VELOCITY_VALID};
        let m = &r.m;
        cols.c.push(m.t_ns, utc, r.log_time_ns, m.seq, m.status, r.flags);
        cols.pos[0].push(m.lat_deg);
        cols.pos[1].push(m.lon_deg);
        cols.pos[2].push(m.height_m);
        let (v, a, s) = (m.status & VELOCITY_VALID != 0, m.status & ATTITUDE_VALID != 0, m.status & STD_VALID != 0);
        let vals = [
            (v, m.v_enu_mps[0]),
            (v, m.v_enu_mps[1]),
            (v, m.v_enu_mps[2]),
            (a, m.roll_deg),
            (a, m.pitch_deg),
            (a, m.heading_deg),
            (s, m.horizontal_std_m),
            (s, m.vertical_std_m),
        ];
        for (i, (ok, x)) in vals.into_iter().enumerate() {
            cols.opt[i].push(ok.then_some(x));
        }
        cols.quality.push(m.quality);
    }
    fn len(cols: &NavCols) -> usize {
        cols.c.t.len()
    }
    fn take(cols: &mut NavCols, schema: &SchemaRef) -> RecordBatch {
        const POS: [&str; 3] = ["lat_deg", "lon_deg", "height_m"];
        const OPT: [&str; 8] = [
            "v_east_mps",
            "v_north_mps",
            "v_up_mps",
            "roll_deg",
            "pitch_deg",
            "heading_deg",
            "horizontal_std_m",
            "vertical_std_m",
        ];
        let (mut a, status, fl) = cols.c.take();
        for (name, v) in POS.into_iter().zip(&mut cols.pos) {
            a.push((name, f64_vec(std::mem::replace(v, Vec::with_capacity(BATCH_ROWS)))));
        }
        for (name, v) in OPT.into_iter().zip(&mut cols.opt) {
            a.push((name, opt_f64_vec(std::mem::take(v))));
        }
        a.push(("quality", u32_vec(std::mem::take(&mut cols.quality))));
        a.push(status);
        a.push(fl);
        // Reference and truth tables have the same columns.
        batch(&REFERENCE_TABLE, schema, a)
    }
}

fn bits_eq(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// A record that came too late for the reorder window.
pub struct Late {
    pub last_written_t_ns: i64,
}

pub struct StreamState<M: Kind> {
    pub stream: Stream,
    window: usize,
    /// A ring: draining the front leaves the rest where it is (a `Vec` moved the whole
    /// window forward on every drain).
    buf: std::collections::VecDeque<Row<M>>,
    /// `buf` is sorted by (t_ns, seq).
    in_order: bool,
    last_emitted_t: Option<i64>,
    max_t_seen: Option<i64>,
    reordered: u64,
    max_disp: i64,
    pub late: u64,
    unverified: u64,
    /// Nominal interval declared by the log (from its metadata / text header), if any.
    pub declared_dt_ns: Option<i64>,
    qc: Option<(SeriesQc, M::Checks, String)>,
    prev: Option<M>,
    cols: M::Cols,
    flag_counts: [u64; 32],
    lag: LagStats,
    writer: Option<TableWriter>,
    /// Rows go to a transient spool instead of the table ([`crate::dataset::spool`]).
    pub spool: bool,
    spool_writer: Option<SpoolWriter>,
    /// The rows bound for the spool: only the columns it holds (the table's time in UTC, log
    /// time, sequence and status are not built for it).
    spool_rows: SpoolBlock,
    schema: SchemaRef,
}

/// Where a stream's rows went: its table, or (IMU streams on the direct path) a spool.
pub enum Sink {
    Table(TableWriter),
    Spool(SpoolWriter),
}

impl<M: Kind> StreamState<M> {
    pub fn new(stream: Stream, window: usize) -> Self {
        Self {
            stream,
            window: window.max(1),
            buf: Default::default(),
            in_order: true,
            last_emitted_t: None,
            max_t_seen: None,
            reordered: 0,
            max_disp: 0,
            late: 0,
            unverified: 0,
            declared_dt_ns: None,
            qc: None,
            prev: None,
            cols: M::Cols::default(),
            flag_counts: [0; 32],
            lag: LagStats::default(),
            writer: None,
            spool: false,
            spool_writer: None,
            spool_rows: SpoolBlock::default(),
            schema: stream.table().arrow_schema(),
        }
    }

    /// Accepts a row in arrival order. Rows older than what was already written are late.
    pub fn push(
        &mut self,
        mut r: Row<M>,
        out_dir: &Path,
        setup: &Setup<'_>,
        ctx: &mut Ctx<'_>,
    ) -> Result<Result<(), Late>, DatasetError> {
        let t = r.m.t_ns();
        if let Some(le) = self.last_emitted_t {
            if t < le {
                self.late += 1;
                return Ok(Err(Late { last_written_t_ns: le }));
            }
        }
        match self.max_t_seen {
            Some(mx) if t < mx => {
                r.flags |= flags::REORDERED;
                self.reordered += 1;
                self.max_disp = self.max_disp.max(mx - t);
            }
            _ => self.max_t_seen = Some(t),
        }
        if r.flags & flags::UNVERIFIED != 0 {
            self.unverified += 1;
        }
        if self.buf.back().is_some_and(|l| (l.m.t_ns(), l.m.seq()) > (t, r.m.seq())) {
            self.in_order = false;
        }
        self.buf.push_back(r);
        if self.buf.len() >= 2 * self.window {
            self.drain(self.window, out_dir, setup, ctx)?;
        }
        Ok(Ok(()))
    }

    fn drain(&mut self, n: usize, out_dir: &Path, setup: &Setup<'_>, ctx: &mut Ctx<'_>) -> Result<(), DatasetError> {
        // Stable: equal (t, seq) keep arrival order, so a duplicate follows its original. Skipped
        // when every row arrived in order (the common case).
        if !self.in_order {
            self.buf.make_contiguous().sort_by_key(|r| (r.m.t_ns(), r.m.seq()));
            self.in_order = true;
        }
        let n = n.min(self.buf.len());
        if n == 0 {
            return Ok(());
        }
        if self.qc.is_none() {
            let name = self.stream.table_name();
            let (dt, src) = match self.declared_dt_ns {
                Some(d) => (d, "declared by the log".to_string()),
                None => match median_dt_ns(self.buf.iter().map(|r| r.m.t_ns())) {
                    Some(d) => (d, format!("median of the first {} steps", self.buf.len().saturating_sub(1))),
                    None => (1_000_000_000, "unknown (fewer than two samples); 1 s assumed".to_string()),
                },
            };
            self.qc = Some((SeriesQc::new(name, dt, setup.segment_gap_samples), M::checks(name, setup, dt), src));
        }
        self.last_emitted_t = Some(self.buf[n - 1].m.t_ns());
        let mut buf = std::mem::take(&mut self.buf);
        let Some(mut qc) = self.qc.take() else {
            return Ok(());
        };
        let (series, checks) = (&mut qc.0, &mut qc.1);
        let k = match self.stream.system() {
            Some(crate::log::System::B) => 1,
            _ => 0,
        };
        let dt_s = series.nominal_dt_ns() as f64 * 1e-9;
        let mut result = Ok(());
        for mut r in buf.drain(..n) {
            if result.is_err() {
                continue;
            }
            let same = self.prev.as_ref().is_some_and(|p| p.same_payload(&r.m));
            r.flags |= series.check(r.m.t_ns(), r.m.seq(), same, ctx.events);
            if r.flags & flags::DUPLICATE == 0 {
                r.flags |= r.m.check(checks, ctx.events);
            }
            // The rate over the sample's nominal interval: the sensor integrates over its own
            // clock's interval, and host-stamped samples' stamp differences jitter (0.2 ms of
            // 5 ms scattered the window estimates by ±5 ms). The first sample of a stream has no
            // interval; a sample after a gap covers more than one nominal interval.
            if r.flags & (flags::UNUSABLE | flags::GAP_BEFORE) == 0 {
                if let (Some(m), Some(p)) = (r.m.imu(), self.prev.as_ref()) {
                    let dt = (m.t_ns - p.t_ns()) as f64 * 1e-9;
                    if dt > 0.5 * dt_s && dt < 1.5 * dt_s {
                        ctx.clock.push(k, m.t_ns, &m.dtheta_rad, dt_s);
                    }
                }
            }
            let mut f = r.flags;
            while f != 0 {
                let b = f.trailing_zeros();
                self.flag_counts[b as usize] += 1;
                f &= f - 1;
            }
            if let Some(lt) = r.log_time_ns {
                self.lag.add(lt.saturating_sub(r.m.t_ns()));
            }
            let pending = match (self.spool, r.m.imu()) {
                (true, Some(m)) => {
                    self.spool_rows.push(m.t_ns, &m.dtheta_rad, &m.dv_mps, r.flags);
                    self.spool_rows.len()
                }
                _ => {
                    M::push(&mut self.cols, &r, ctx.time_scale.to_utc_us(r.m.t_ns()));
                    M::len(&self.cols)
                }
            };
            self.prev = Some(r.m);
            if pending >= BATCH_ROWS {
                result = self.flush(out_dir);
            }
        }
        self.buf = buf;
        self.qc = Some(qc);
        result
    }

    fn flush(&mut self, out_dir: &Path) -> Result<(), DatasetError> {
        if self.spool {
            let rows = std::mem::take(&mut self.spool_rows);
            let w = self.open_spool(out_dir)?;
            if !rows.is_empty() {
                // The writer's errors name its file.
                w.write(&rows).map_err(|source| DatasetError::Io { path: "spool".into(), source })?;
            }
            self.spool_rows = rows;
            self.spool_rows.clear();
            return Ok(());
        }
        let b = M::take(&mut self.cols, &self.schema);
        let w = self.open(out_dir)?;
        if b.num_rows() > 0 {
            w.write(b)?;
        }
        Ok(())
    }

    fn open(&mut self, out_dir: &Path) -> Result<&mut TableWriter, DatasetError> {
        if self.writer.is_none() {
            let name = self.stream.table_name();
            let path = out_dir.join(format!("{name}.parquet"));
            self.writer = Some(TableWriter::create(&path, &self.stream.table(), name)?);
        }
        Ok(self.writer.as_mut().expect("writer just opened"))
    }

    /// Emits everything still buffered, closes the checks; the writer stays open for `commit`.
    pub fn finish(
        &mut self,
        out_dir: &Path,
        setup: &Setup<'_>,
        ctx: &mut Ctx<'_>,
    ) -> Result<StreamReport, DatasetError> {
        let n = self.buf.len();
        self.drain(n, out_dir, setup, ctx)?;
        self.flush(out_dir)?;
        let name = self.stream.table_name();
        if self.reordered > 0 {
            let mut e = event(
                name,
                "reordered",
                0,
                0,
                self.reordered as i64,
                format!(
                    "{} rows arrived out of sensor-time order (up to {:.6} s early) and were moved into place",
                    self.reordered,
                    self.max_disp as f64 * 1e-9
                ),
            );
            e.t_ns = None;
            e.t_end_ns = None;
            e.value = Some(self.max_disp as f64 * 1e-9);
            e.value_unit = Some("s");
            ctx.events.push(e);
        }
        let (series, checks, src) = match self.qc.as_mut() {
            Some((s, c, src)) => {
                M::finish_checks(c, ctx.events);
                (s.counts.clone(), Some(M::checks_json(c)), src.clone())
            }
            None => (SeriesCounts::default(), None, "no rows".to_string()),
        };
        let mut hist = self.qc.as_ref().map(|q| q.0.hist.clone()).unwrap_or_default();
        hist.finalize();
        let flag_counts = crate::qc::flags::LEGEND
            .iter()
            .filter(|(b, _, _)| self.flag_counts[*b as usize] > 0)
            .map(|(b, n, _)| (n.to_string(), self.flag_counts[*b as usize]))
            .collect();
        Ok(StreamReport {
            table: name.to_string(),
            topic: self.stream.topic().to_string(),
            rows: series.rows,
            nominal_dt_ns: hist.nominal_dt_ns,
            nominal_dt_source: src,
            series,
            dt_histogram: hist,
            reordered: self.reordered,
            max_reorder_displacement_ns: self.max_disp,
            late_rejected: self.late,
            unverified: self.unverified,
            flag_counts,
            log_minus_sensor_time: (self.lag.rows > 0)
                .then(|| LagStats { mean_ns: self.lag.sum as f64 / self.lag.rows as f64, ..self.lag }),
            values: checks.unwrap_or(serde_json::Value::Null),
        })
    }

    fn open_spool(&mut self, out_dir: &Path) -> Result<&mut SpoolWriter, DatasetError> {
        if self.spool_writer.is_none() {
            let name = self.stream.table_name();
            let path = out_dir.join(spool_name(name));
            let w = SpoolWriter::create(&path, name)
                .map_err(|source| DatasetError::Io { path: path.display().to_string(), source })?;
            self.spool_writer = Some(w);
        }
        self.spool_writer.as_mut().ok_or_else(|| DatasetError::WriterGone { path: out_dir.display().to_string() })
    }

    pub fn take_writer(&mut self, out_dir: &Path) -> Result<Sink, DatasetError> {
        if self.spool {
            self.open_spool(out_dir)?;
            let w = self.spool_writer.take();
            return w.map(Sink::Spool).ok_or_else(|| DatasetError::WriterGone { path: out_dir.display().to_string() });
        }
        self.open(out_dir)?;
        let w = self.writer.take();
        w.map(Sink::Table).ok_or_else(|| DatasetError::WriterGone { path: out_dir.display().to_string() })
    }
}
