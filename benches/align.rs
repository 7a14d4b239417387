//! The self-alignment alone (`nav::align::Alignment`: 300 s coarse, then the 15-state filter
//! with zero-velocity updates at 1 Hz and covariance propagation at 10 Hz), over a 2 h window of
//! 200 Hz increments generated beforehand (a static base seen through a turning table, values
//! only plausible), so only the alignment is timed. Prints figures (BENCHMARKS.md), asserts
//! nothing about time. `cargo bench --bench align`. One core; the best of three runs.

use std::time::Instant;

use nalgebra::Vector3;
use rinspipe::nav::align::{Alignment, FineStart};
use rinspipe::nav::earth::EarthModel;

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let (rate, seconds) = (200.0, 7200.0);
    let dt = 1.0 / rate;
    // A little more than the window: its end falls a sample or two after 2 h.
    let n = (seconds * rate) as usize + 1000;
    let (lat, w, g) = (30f64.to_radians(), 7.292115e-5, 9.79);
    // Earth rate and gravity in an IMU turning 6 °/s for 30 s of every 90 s about its z axis.
    let samples: Vec<(Vector3<f64>, Vector3<f64>)> = (0..n)
        .map(|k| {
            let t = k as f64 * dt;
            let turning = (t % 90.0) < 30.0;
            let th = (t / 90.0).floor() * std::f64::consts::PI
                + if turning { (t % 90.0) * 6f64.to_radians() } else { std::f64::consts::PI };
            let (s, c) = th.sin_cos();
            let wn = Vector3::new(0.0, w * lat.cos(), w * lat.sin());
            let wp = Vector3::new(
                c * wn.x + s * wn.y,
                -s * wn.x + c * wn.y,
                wn.z + if turning { 6f64.to_radians() } else { 0.0 },
            );
            (wp * dt, Vector3::new(0.0, 0.0, g) * dt)
        })
        .collect();
    // The replay's own settings for a 2 h moored window (`[replay.align]` defaults).
    let settings = rinspipe::replay::AlignConfig { window_s: seconds, ..Default::default() }.settings(g);
    let site = FineStart { lat, lon: 0.0, h: 0.0, v_n: Vector3::zeros() };
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = Instant::now();
        let mut a = Alignment::new(settings, &EarthModel::default(), &site);
        let mut done = None;
        for (th, dv) in &samples {
            if let Some(r) = a.push(th, dv, dt).unwrap() {
                done = Some(r);
                break;
            }
        }
        let s = t0.elapsed().as_secs_f64();
        assert!(done.is_some(), "the window did not complete");
        best = best.min(s);
    }
    println!(
        "align: 2 h window at 200 Hz ({n} samples): best {best:.3} s = {:.1} M samples/s (issue 14: < 2 s)",
        n as f64 / best / 1e6
    );
}
