// Exact latency statistics of a load run: every sample is kept and the
// percentiles are order statistics of all of them (no histogram, no
// sketch), so p99.9 of 10,000 calls is the 9,990th smallest latency.
//
// Definition (nearest rank): for n samples sorted ascending x_1 <= ... <=
// x_n and 0 < p <= 100, the p-th percentile is x_k with
// k = ceil(p / 100 * n), i.e. the smallest sample such that at least p% of
// the samples are <= it. p = 100 is the maximum; p50 of {1, 2, 3, 4} is 2
// (not 2.5: no interpolation, every reported figure is a latency that was
// measured). The rank is computed in integers from p given in thousandths
// of a percent, so p99.9 of 1000 samples is exactly x_999.
//
// Usage:
//   LatencySamples samples;
//   samples.Add(1.5);  // milliseconds
//   LatencySummary s = samples.Summarize();  // s.p99_ms, s.max_ms, ...
//   double p = NearestRankPercentile(sorted, 99.9);
//
// Cost: Add is amortised O(1); Summarize sorts a copy, O(n log n). 8 bytes
// per sample (a million calls are 8 MB).
//
// Thread safety: thread-compatible.
#ifndef BLINDSPOT_CLIENT_LOAD_LATENCY_STATS_H_
#define BLINDSPOT_CLIENT_LOAD_LATENCY_STATS_H_

#include <cstdint>
#include <vector>

namespace blindspot::load {

// The 1-based nearest rank of percentile `p` (0 < p <= 100) among n >= 1
// samples: ceil(p / 100 * n), at least 1, at most n. p is rounded to
// thousandths of a percent first (99.9 is exactly 99900 / 1000).
int64_t NearestRank(double p, int64_t n);

// The nearest-rank percentile of `sorted` (ascending, non-empty); 0 for an
// empty vector. p outside (0, 100] is clamped into it.
double NearestRankPercentile(const std::vector<double>& sorted, double p);

struct LatencySummary {
  int64_t count = 0;
  // Zero when count == 0.
  double min_ms = 0.0;
  double mean_ms = 0.0;
  double p50_ms = 0.0;
  double p90_ms = 0.0;
  double p99_ms = 0.0;
  double p999_ms = 0.0;
  double max_ms = 0.0;
};

// Summary of unsorted samples (sorted in place).
LatencySummary Summarize(std::vector<double>* samples_ms);

// Samples of one latency, milliseconds.
class LatencySamples {
 public:
  void Add(double ms) { samples_ms_.push_back(ms); }
  int64_t count() const { return static_cast<int64_t>(samples_ms_.size()); }
  const std::vector<double>& samples_ms() const { return samples_ms_; }
  // The summary of every sample so far (sorts a copy).
  LatencySummary Summarize() const;

 private:
  std::vector<double> samples_ms_;
};

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_LATENCY_STATS_H_
