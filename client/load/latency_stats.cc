#include "client/load/latency_stats.h"

#include <algorithm>
#include <cmath>

namespace blindspot::load {

int64_t NearestRank(double p, int64_t n) {
  if (n <= 0) return 0;
  // p in thousandths of a percent, so that the rank is integer arithmetic:
  // rank = ceil(p_milli * n / 100000).
  int64_t p_milli = std::llround(p * 1000.0);
  p_milli = std::clamp<int64_t>(p_milli, 1, 100'000);
  const int64_t rank = (p_milli * n + 99'999) / 100'000;
  return std::clamp<int64_t>(rank, 1, n);
}

double NearestRankPercentile(const std::vector<double>& sorted, double p) {
  if (sorted.empty()) return 0.0;
  const int64_t rank = NearestRank(p, static_cast<int64_t>(sorted.size()));
  return sorted[static_cast<size_t>(rank - 1)];
}

LatencySummary Summarize(std::vector<double>* samples_ms) {
  LatencySummary s;
  std::vector<double>& v = *samples_ms;
  s.count = static_cast<int64_t>(v.size());
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  double sum = 0.0;
  for (double x : v) sum += x;
  s.min_ms = v.front();
  s.mean_ms = sum / static_cast<double>(v.size());
  s.p50_ms = NearestRankPercentile(v, 50.0);
  s.p90_ms = NearestRankPercentile(v, 90.0);
  s.p99_ms = NearestRankPercentile(v, 99.0);
  s.p999_ms = NearestRankPercentile(v, 99.9);
  s.max_ms = v.back();
  return s;
}

LatencySummary LatencySamples::Summarize() const {
  std::vector<double> copy = samples_ms_;
  return load::Summarize(&copy);
}

}  // namespace blindspot::load
