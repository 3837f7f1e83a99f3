//! Deadline statistics of the control loop: tick period, jitter (|period - nominal|) and
//! execution time in fixed 1 us histograms, overruns, and a lock-free published snapshot
//! (atomics) that the API reads.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

/// Histogram range (us); longer values land in the last bucket.
const BUCKETS: usize = 5_000;

/// A fixed 1 us histogram (allocated once, before the loop starts).
#[derive(Debug)]
pub(crate) struct Histogram {
    counts: Vec<u32>,
    total: u64,
    max_us: f64,
}

impl Histogram {
    pub(crate) fn new() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            total: 0,
            max_us: 0.0,
        }
    }

    pub(crate) fn add(&mut self, us: f64) {
        let b = (us.max(0.0) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.total += 1;
        self.max_us = self.max_us.max(us);
    }

    /// The `p`-quantile (0..1) in us (bucket upper edge).
    pub(crate) fn quantile(&self, p: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let want = ((self.total as f64) * p).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, c) in self.counts.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= want {
                return (i + 1) as f64;
            }
        }
        self.max_us
    }
}

/// Published numbers (f64 stored as bits). Written by the control thread only.
#[derive(Debug, Default)]
pub struct SharedStats {
    ticks: AtomicU64,
    overruns: AtomicU64,
    period_mean_us: AtomicU64,
    jitter_p50_us: AtomicU64,
    jitter_p99_us: AtomicU64,
    jitter_max_us: AtomicU64,
    exec_p50_us: AtomicU64,
    exec_p99_us: AtomicU64,
    exec_max_us: AtomicU64,
    sim_steps: AtomicU64,
    telemetry_dropped: AtomicU64,
    events_dropped: AtomicU64,
    commands_received: AtomicU64,
    refused_targets: AtomicU64,
}

fn f(a: &AtomicU64) -> f64 {
    f64::from_bits(a.load(Ordering::Relaxed))
}

fn setf(a: &AtomicU64, v: f64) {
    a.store(v.to_bits(), Ordering::Relaxed);
}

/// A snapshot of the loop's deadline statistics (`GET /api/v1/diagnostics`).
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// Nominal period (us).
    pub period_nominal_us: f64,
    /// Mean measured period (us).
    pub period_mean_us: f64,
    /// Median |period - nominal| (us).
    pub jitter_p50_us: f64,
    /// 99th percentile |period - nominal| (us).
    pub jitter_p99_us: f64,
    /// Largest |period - nominal| (us).
    pub jitter_max_us: f64,
    /// Median work time of a tick (us).
    pub exec_p50_us: f64,
    /// 99th percentile work time of a tick (us).
    pub exec_p99_us: f64,
    /// Largest work time of a tick (us).
    pub exec_max_us: f64,
    /// Ticks whose work overran the period, or that started a whole period late.
    pub overruns: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Simulated control periods run (ticks x sim speed).
    pub sim_steps: u64,
    /// Simulated time per real time.
    pub sim_speed: f64,
    /// Telemetry frames dropped because the consumer was behind.
    pub telemetry_dropped: u64,
    /// Loop events dropped (should stay 0).
    pub events_dropped: u64,
    /// Commands received.
    pub commands_received: u64,
    /// Joint targets refused by the limit or velocity checks.
    pub refused_targets: u64,
}

impl SharedStats {
    pub(crate) fn inc_telemetry_dropped(&self) {
        self.telemetry_dropped.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn inc_events_dropped(&self) {
        self.events_dropped.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn inc_commands(&self) {
        self.commands_received.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn inc_refused(&self) {
        self.refused_targets.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn add_sim_steps(&self, n: u64) {
        self.sim_steps.fetch_add(n, Ordering::Relaxed);
    }

    /// Publishes the histograms' summary (called every few ticks by the loop).
    pub(crate) fn publish(
        &self,
        ticks: u64,
        overruns: u64,
        period_sum_us: f64,
        jitter: &Histogram,
        exec: &Histogram,
    ) {
        self.ticks.store(ticks, Ordering::Relaxed);
        self.overruns.store(overruns, Ordering::Relaxed);
        let periods = jitter.total.max(1) as f64;
        setf(&self.period_mean_us, period_sum_us / periods);
        setf(&self.jitter_p50_us, jitter.quantile(0.5));
        setf(&self.jitter_p99_us, jitter.quantile(0.99));
        setf(&self.jitter_max_us, jitter.max_us);
        setf(&self.exec_p50_us, exec.quantile(0.5));
        setf(&self.exec_p99_us, exec.quantile(0.99));
        setf(&self.exec_max_us, exec.max_us);
    }

    /// Reads a snapshot.
    pub fn snapshot(&self, period_nominal_us: f64, sim_speed: f64) -> Snapshot {
        let u = |a: &AtomicU64| a.load(Ordering::Relaxed);
        Snapshot {
            period_nominal_us,
            period_mean_us: f(&self.period_mean_us),
            jitter_p50_us: f(&self.jitter_p50_us),
            jitter_p99_us: f(&self.jitter_p99_us),
            jitter_max_us: f(&self.jitter_max_us),
            exec_p50_us: f(&self.exec_p50_us),
            exec_p99_us: f(&self.exec_p99_us),
            exec_max_us: f(&self.exec_max_us),
            overruns: u(&self.overruns),
            ticks: u(&self.ticks),
            sim_steps: u(&self.sim_steps),
            sim_speed,
            telemetry_dropped: u(&self.telemetry_dropped),
            events_dropped: u(&self.events_dropped),
            commands_received: u(&self.commands_received),
            refused_targets: u(&self.refused_targets),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_a_known_distribution() {
        let mut h = Histogram::new();
        for i in 0..100 {
            h.add(i as f64 + 0.5);
        }
        assert_eq!(h.quantile(0.5), 50.0);
        assert_eq!(h.quantile(0.99), 99.0);
        assert_eq!(h.max_us, 99.5);
    }
}
