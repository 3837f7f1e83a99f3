//! Deadline statistics of the control loop: tick period, jitter (|period - nominal|) and
//! execution time in fixed 1 us histograms, overruns, the e-stop latency in ticks, and a
//! lock-free published snapshot (atomics) that the API reads.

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
#[derive(Debug)]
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
    /// The control thread's `SCHED_FIFO` priority (0: normal scheduling).
    realtime_priority: AtomicU64,
    /// The tick (telemetry `seq`) that started last.
    current_tick: AtomicU64,
    /// [`current_tick`](Self::current_tick) when the latest e-stop was requested (`NONE`: never).
    estop_requested_tick: AtomicU64,
    /// The tick in which the loop braked for it (`NONE`: not yet).
    estop_braked_tick: AtomicU64,
}

/// "No tick" in the e-stop fields.
const NONE: u64 = u64::MAX;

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
    /// The control thread's `SCHED_FIFO` priority; 0 when it runs under the normal scheduler.
    pub realtime_priority: u64,
    /// The tick that was running when the latest e-stop was requested.
    pub estop_requested_tick: Option<u64>,
    /// The tick in which the loop engaged the brakes for it.
    pub estop_braked_tick: Option<u64>,
    /// `estop_braked_tick - estop_requested_tick`: 0 when the running tick saw the request, 1
    /// when the next one did ("within one tick"); `None` until both are known.
    pub estop_latency_ticks: Option<u64>,
}

impl Default for SharedStats {
    fn default() -> Self {
        Self {
            ticks: AtomicU64::new(0),
            overruns: AtomicU64::new(0),
            period_mean_us: AtomicU64::new(0),
            jitter_p50_us: AtomicU64::new(0),
            jitter_p99_us: AtomicU64::new(0),
            jitter_max_us: AtomicU64::new(0),
            exec_p50_us: AtomicU64::new(0),
            exec_p99_us: AtomicU64::new(0),
            exec_max_us: AtomicU64::new(0),
            sim_steps: AtomicU64::new(0),
            telemetry_dropped: AtomicU64::new(0),
            events_dropped: AtomicU64::new(0),
            commands_received: AtomicU64::new(0),
            refused_targets: AtomicU64::new(0),
            realtime_priority: AtomicU64::new(0),
            current_tick: AtomicU64::new(0),
            estop_requested_tick: AtomicU64::new(NONE),
            estop_braked_tick: AtomicU64::new(NONE),
        }
    }
}

impl SharedStats {
    /// The loop: tick `seq` starts (before it reads the e-stop flag).
    pub(crate) fn tick_started(&self, seq: u64) {
        self.current_tick.store(seq, Ordering::SeqCst);
    }

    /// The loop: tick `seq` engaged the brakes for an e-stop.
    pub(crate) fn estop_braked(&self, seq: u64) {
        self.estop_braked_tick.store(seq, Ordering::SeqCst);
    }

    /// The API, just before it raises the e-stop flag: notes the running tick (and forgets the
    /// previous e-stop's braking tick).
    pub fn estop_requested(&self) {
        self.estop_braked_tick.store(NONE, Ordering::SeqCst);
        let tick = self.current_tick.load(Ordering::SeqCst);
        self.estop_requested_tick.store(tick, Ordering::SeqCst);
    }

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
    pub(crate) fn set_realtime_priority(&self, p: u8) {
        self.realtime_priority
            .store(u64::from(p), Ordering::Relaxed);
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
        let tick = |a: &AtomicU64| Some(a.load(Ordering::SeqCst)).filter(|t| *t != NONE);
        let requested = tick(&self.estop_requested_tick);
        let braked = tick(&self.estop_braked_tick);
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
            realtime_priority: u(&self.realtime_priority),
            estop_requested_tick: requested,
            estop_braked_tick: braked,
            estop_latency_ticks: match (requested, braked) {
                (Some(r), Some(b)) => b.checked_sub(r),
                _ => None,
            },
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

    #[test]
    fn estop_latency_counts_ticks_from_the_request_to_the_brakes() {
        let s = SharedStats::default();
        let snap = s.snapshot(1000.0, 1.0);
        assert_eq!(snap.estop_requested_tick, None);
        assert_eq!(snap.estop_latency_ticks, None);
        s.tick_started(41);
        s.estop_requested();
        assert_eq!(s.snapshot(1000.0, 1.0).estop_latency_ticks, None);
        s.tick_started(42);
        s.estop_braked(42);
        let snap = s.snapshot(1000.0, 1.0);
        assert_eq!(snap.estop_requested_tick, Some(41));
        assert_eq!(snap.estop_braked_tick, Some(42));
        assert_eq!(snap.estop_latency_ticks, Some(1));
        // A second request forgets the first braking tick.
        s.tick_started(100);
        s.estop_requested();
        assert_eq!(s.snapshot(1000.0, 1.0).estop_latency_ticks, None);
    }
}
