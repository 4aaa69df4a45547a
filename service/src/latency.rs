//! Latency summaries over a sliding window of recent samples.

use stiction_shared::StageLatency;

/// The most recent `capacity` durations of one stage, in microseconds.
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    samples_us: Vec<f64>,
    next: usize,
    capacity: usize,
}

impl LatencyWindow {
    /// A window over the last `capacity` samples (at least one).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            samples_us: Vec::with_capacity(capacity),
            next: 0,
            capacity,
        }
    }

    /// Adds one sample, replacing the oldest once full.
    pub fn record_us(&mut self, us: f64) {
        if self.samples_us.len() < self.capacity {
            self.samples_us.push(us);
        } else {
            self.samples_us[self.next] = us;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Adds a sample given in nanoseconds.
    pub fn record_ns(&mut self, ns: u64) {
        self.record_us(ns as f64 / 1000.0);
    }

    /// Samples in the window.
    pub fn len(&self) -> usize {
        self.samples_us.len()
    }

    /// Whether the window is empty.
    pub fn is_empty(&self) -> bool {
        self.samples_us.is_empty()
    }

    /// p50, p99 and maximum of the window (nearest-rank), named `stage`.
    pub fn summary(&self, stage: &str) -> StageLatency {
        let mut sorted = self.samples_us.clone();
        sorted.sort_by(f64::total_cmp);
        StageLatency {
            stage: stage.to_owned(),
            count: sorted.len() as u64,
            p50_us: percentile(&sorted, 50.0),
            p99_us: percentile(&sorted, 99.0),
            max_us: sorted.last().copied().unwrap_or(0.0),
        }
    }
}

/// Nearest-rank percentile of sorted samples; 0 for none.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let sorted: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&sorted, 50.0), 50.0);
        assert_eq!(percentile(&sorted, 99.0), 99.0);
        assert_eq!(percentile(&sorted, 100.0), 100.0);
        assert_eq!(percentile(&[7.0], 99.0), 7.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
    }

    #[test]
    fn the_window_forgets_the_oldest() {
        let mut w = LatencyWindow::new(3);
        for v in [100.0, 1.0, 2.0, 3.0] {
            w.record_us(v);
        }
        let s = w.summary("x");
        assert_eq!(s.count, 3);
        assert_eq!(s.max_us, 3.0);
        assert_eq!(s.p50_us, 2.0);
    }
}
