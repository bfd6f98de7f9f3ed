#include "server/metrics.h"

#include <google/protobuf/descriptor.h>
#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <fstream>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "server/status_convert.h"

namespace blindspot::server {
namespace {

constexpr char kPlannerServicePrefix[] = "/blindspot.v1.PlannerService/";
// gRPC's canonical codes are 0 (OK) .. 16 (UNAUTHENTICATED).
constexpr int kNumCodes = 17;
constexpr int kUnknownCode = static_cast<int>(grpc::StatusCode::UNKNOWN);

}  // namespace

// One RPC's counters, on its own cache lines so that RPCs recorded on
// different threads do not share a line.
class alignas(64) RpcMetrics::Series {
 public:
  explicit Series(std::string rpc) : rpc_(std::move(rpc)) {}

  void Record(int code, int bucket, uint64_t latency_ns) {
    calls_by_code_[code].fetch_add(1, std::memory_order_relaxed);
    buckets_[bucket].fetch_add(1, std::memory_order_relaxed);
    sum_ns_.fetch_add(latency_ns, std::memory_order_relaxed);
  }

  bool called() const {
    for (const auto& c : calls_by_code_) {
      if (c.load(std::memory_order_relaxed) != 0) return true;
    }
    return false;
  }

  void Fill(v1::RpcStats* out) const {
    out->set_rpc(rpc_);
    for (int code = 0; code < kNumCodes; ++code) {
      const uint64_t n = calls_by_code_[code].load(std::memory_order_relaxed);
      if (n == 0) continue;
      (*out->mutable_calls_by_code())[StatusCodeName(
          static_cast<absl::StatusCode>(code))] = n;
    }
    v1::LatencyHistogram* h = out->mutable_latency();
    uint64_t count = 0;
    for (double bound : kLatencyBucketBoundsMs) h->add_upper_bounds_ms(bound);
    for (const auto& b : buckets_) {
      const uint64_t n = b.load(std::memory_order_relaxed);
      h->add_counts(n);
      count += n;
    }
    h->set_count(count);
    h->set_sum_ms(static_cast<double>(sum_ns_.load(std::memory_order_relaxed)) /
                  1e6);
  }

  const std::string& rpc() const { return rpc_; }

 private:
  const std::string rpc_;
  std::array<std::atomic<uint64_t>, kNumCodes> calls_by_code_{};
  std::array<std::atomic<uint64_t>, kLatencyBuckets> buckets_{};
  std::atomic<uint64_t> sum_ns_{0};
};

int LatencyBucketIndex(double latency_ms) {
  // lower_bound: the first bound >= latency_ms; NaN compares false with
  // every bound and lands past the end (the +Inf bucket).
  if (std::isnan(latency_ms)) return kLatencyBuckets - 1;
  const auto it = std::lower_bound(kLatencyBucketBoundsMs.begin(),
                                   kLatencyBucketBoundsMs.end(), latency_ms);
  return static_cast<int>(it - kLatencyBucketBoundsMs.begin());
}

std::string RpcNameOf(absl::string_view full_method) {
  if (full_method.size() < 2 || full_method[0] != '/') return kUnknownRpc;
  if (absl::StartsWith(full_method, kPlannerServicePrefix)) {
    absl::string_view method =
        full_method.substr(sizeof(kPlannerServicePrefix) - 1);
    if (method.empty()) return kUnknownRpc;
    return std::string(method);
  }
  return std::string(full_method.substr(1));
}

std::vector<std::string> ServedMethods() {
  std::vector<std::string> methods;
  const google::protobuf::ServiceDescriptor* service =
      v1::ServerStats::descriptor()->file()->FindServiceByName(
          "PlannerService");
  if (service != nullptr) {
    for (int i = 0; i < service->method_count(); ++i) {
      methods.push_back(
          absl::StrCat(kPlannerServicePrefix, service->method(i)->name()));
    }
  }
  methods.push_back("/grpc.health.v1.Health/Check");
  methods.push_back("/grpc.health.v1.Health/Watch");
  methods.push_back(
      "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo");
  return methods;
}

RpcMetrics::RpcMetrics(const std::vector<std::string>& full_methods) {
  for (const std::string& method : full_methods) {
    const std::string rpc = RpcNameOf(method);
    auto [it, inserted] = by_rpc_.try_emplace(rpc, nullptr);
    if (inserted) {
      series_.push_back(std::make_unique<Series>(rpc));
      it->second = series_.back().get();
    }
    by_method_.try_emplace(method, it->second);
  }
  auto [it, inserted] = by_rpc_.try_emplace(kUnknownRpc, nullptr);
  if (inserted) {
    series_.push_back(std::make_unique<Series>(kUnknownRpc));
    it->second = series_.back().get();
  }
  unknown_ = it->second;
  std::sort(
      series_.begin(), series_.end(),
      [](const std::unique_ptr<Series>& a, const std::unique_ptr<Series>& b) {
        return a->rpc() < b->rpc();
      });
}

RpcMetrics::~RpcMetrics() = default;

RpcMetrics::Series* RpcMetrics::FindMethod(const char* full_method) const {
  if (full_method == nullptr) return unknown_;
  const auto it = by_method_.find(absl::string_view(full_method));
  return it == by_method_.end() ? unknown_ : it->second;
}

RpcMetrics::Series* RpcMetrics::FindRpc(absl::string_view rpc) const {
  const auto it = by_rpc_.find(rpc);
  return it == by_rpc_.end() ? unknown_ : it->second;
}

void RpcMetrics::Record(Series* series, grpc::StatusCode code,
                        double latency_ms) {
  int c = static_cast<int>(code);
  if (c < 0 || c >= kNumCodes) c = kUnknownCode;
  if (!(latency_ms > 0.0)) latency_ms = 0.0;  // negative or NaN
  const double ns = std::min(latency_ms * 1e6, 1e18);
  series->Record(c, LatencyBucketIndex(latency_ms), static_cast<uint64_t>(ns));
}

void RpcMetrics::FillRpcStats(v1::ServerStats* stats) const {
  for (const std::unique_ptr<Series>& series : series_) {
    if (series.get() == unknown_ && !series->called()) continue;
    series->Fill(stats->add_rpcs());
  }
}

void ReplicaId::Set(std::string id) {
  if (claimed_.exchange(true)) return;
  id_ = std::move(id);
  ready_.store(true, std::memory_order_release);
}

absl::string_view ReplicaId::Get() const {
  if (!ready_.load(std::memory_order_acquire)) return {};
  return id_;
}

// ------------------------------------------------------------ interceptor

namespace {

using grpc::experimental::InterceptionHookPoints;

class MetricsInterceptor final : public grpc::experimental::Interceptor {
 public:
  MetricsInterceptor(RpcMetrics::Series* series, const ReplicaId* replica_id)
      : series_(series),
        replica_id_(replica_id),
        start_(std::chrono::steady_clock::now()) {}

  void Intercept(
      grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(
            InterceptionHookPoints::PRE_SEND_INITIAL_METADATA)) {
      const absl::string_view id = replica_id_->Get();
      std::multimap<std::string, std::string>* metadata =
          methods->GetSendInitialMetadata();
      if (!id.empty() && metadata != nullptr) {
        metadata->emplace(kReplicaHeader, std::string(id));
      }
    }
    if (methods->QueryInterceptionHookPoint(
            InterceptionHookPoints::PRE_SEND_STATUS)) {
      const double ms = std::chrono::duration<double, std::milli>(
                            std::chrono::steady_clock::now() - start_)
                            .count();
      RpcMetrics::Record(series_, methods->GetSendStatus().error_code(), ms);
    }
    methods->Proceed();
  }

 private:
  RpcMetrics::Series* const series_;
  const ReplicaId* const replica_id_;
  const std::chrono::steady_clock::time_point start_;
};

class MetricsInterceptorFactory final
    : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit MetricsInterceptorFactory(ServerMetrics* metrics)
      : metrics_(metrics) {}

  grpc::experimental::Interceptor* CreateServerInterceptor(
      grpc::experimental::ServerRpcInfo* info) override {
    return new MetricsInterceptor(metrics_->rpcs().FindMethod(info->method()),
                                  &metrics_->replica_id());
  }

 private:
  ServerMetrics* const metrics_;
};

}  // namespace

std::vector<
    std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>>
MakeMetricsInterceptorCreators(ServerMetrics* metrics) {
  std::vector<
      std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>>
      creators;
  creators.push_back(std::make_unique<MetricsInterceptorFactory>(metrics));
  return creators;
}

uint64_t ResidentMemoryBytes() {
  // statm: size resident shared text lib data dt, in pages.
  std::ifstream statm("/proc/self/statm");
  uint64_t size_pages = 0;
  uint64_t resident_pages = 0;
  if (!(statm >> size_pages >> resident_pages)) return 0;
  const long page_bytes = sysconf(_SC_PAGESIZE);
  return page_bytes > 0 ? resident_pages * static_cast<uint64_t>(page_bytes)
                        : 0;
}

// ------------------------------------------------------------- exposition

std::string EscapeLabelValue(absl::string_view value) {
  std::string out;
  out.reserve(value.size());
  for (char c : value) {
    switch (c) {
      case '\\':
        out += "\\\\";
        break;
      case '"':
        out += "\\\"";
        break;
      case '\n':
        out += "\\n";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string FormatPrometheusDouble(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  char buffer[64];
  const std::to_chars_result r =
      std::to_chars(buffer, buffer + sizeof(buffer), value);
  return std::string(buffer, r.ptr);
}

namespace {

void Family(std::string* out, absl::string_view name, absl::string_view type,
            absl::string_view help) {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type,
                  "\n");
}

void Gauge(std::string* out, absl::string_view name, absl::string_view help,
           absl::string_view value) {
  Family(out, name, "gauge", help);
  absl::StrAppend(out, name, " ", value, "\n");
}

}  // namespace

std::string RenderPrometheusText(const v1::ServerStats& stats) {
  std::string out;
  constexpr absl::string_view kLatency = "blindspot_rpc_latency_ms";
  Family(&out, kLatency, "histogram",
         "Latency of completed RPCs, from arrival to status sent, "
         "milliseconds.");
  for (const v1::RpcStats& rpc : stats.rpcs()) {
    const std::string label = EscapeLabelValue(rpc.rpc());
    const v1::LatencyHistogram& h = rpc.latency();
    uint64_t cumulative = 0;
    for (int i = 0; i < h.counts_size(); ++i) {
      cumulative += h.counts(i);
      const std::string le = i < h.upper_bounds_ms_size()
                                 ? FormatPrometheusDouble(h.upper_bounds_ms(i))
                                 : "+Inf";
      absl::StrAppend(&out, kLatency, "_bucket{rpc=\"", label, "\",le=\"", le,
                      "\"} ", cumulative, "\n");
    }
    absl::StrAppend(&out, kLatency, "_sum{rpc=\"", label, "\"} ",
                    FormatPrometheusDouble(h.sum_ms()), "\n");
    absl::StrAppend(&out, kLatency, "_count{rpc=\"", label, "\"} ", h.count(),
                    "\n");
  }

  constexpr absl::string_view kCalls = "blindspot_rpc_calls_total";
  Family(&out, kCalls, "counter", "Completed RPCs by status code.");
  for (const v1::RpcStats& rpc : stats.rpcs()) {
    const std::string label = EscapeLabelValue(rpc.rpc());
    // Sorted by code name (the proto map has no order).
    std::vector<std::pair<std::string, uint64_t>> codes(
        rpc.calls_by_code().begin(), rpc.calls_by_code().end());
    std::sort(codes.begin(), codes.end());
    for (const auto& [code, n] : codes) {
      absl::StrAppend(&out, kCalls, "{rpc=\"", label, "\",code=\"",
                      EscapeLabelValue(code), "\"} ", n, "\n");
    }
  }

  Gauge(&out, "blindspot_live_vehicles", "Vehicles the server holds.",
        absl::StrCat(stats.live_vehicles()));

  struct VehicleFamily {
    const char* name;
    const char* help;
    uint64_t (v1::VehicleStats::*get)() const;
  };
  const VehicleFamily vehicle_families[] = {
      {"blindspot_vehicle_map_known_cells",
       "Leaves of the vehicle's octree (free or occupied cells, pruned "
       "blocks count once).",
       &v1::VehicleStats::map_known_cells},
      {"blindspot_vehicle_map_memory_bytes",
       "Memory of the vehicle's map: octree and dense local window, bytes.",
       &v1::VehicleStats::map_memory_bytes},
      {"blindspot_vehicle_map_revision",
       "The vehicle's map revision (bumped by every map change).",
       &v1::VehicleStats::map_revision},
  };
  for (const VehicleFamily& family : vehicle_families) {
    Family(&out, family.name, "gauge", family.help);
    for (const v1::VehicleStats& vehicle : stats.vehicles()) {
      absl::StrAppend(&out, family.name, "{vehicle=\"",
                      EscapeLabelValue(vehicle.vehicle_id()), "\"} ",
                      (vehicle.*family.get)(), "\n");
    }
  }

  Gauge(&out, "blindspot_workers", "Planning worker threads.",
        absl::StrCat(stats.workers()));
  Gauge(&out, "blindspot_worker_queue_depth",
        "Tasks waiting for a planning worker now.",
        absl::StrCat(stats.worker_queue_depth()));
  Gauge(&out, "blindspot_resident_memory_bytes",
        "Resident set size of the server process, bytes.",
        absl::StrCat(stats.resident_memory_bytes()));
  Gauge(&out, "blindspot_uptime_seconds", "Seconds since the server started.",
        FormatPrometheusDouble(stats.uptime_s()));
  Family(&out, "blindspot_replica_info", "gauge",
         "The replica id this server sends in x-blindspot-replica (always "
         "1).");
  absl::StrAppend(&out, "blindspot_replica_info{replica=\"",
                  EscapeLabelValue(stats.replica_id()), "\"} 1\n");
  return out;
}

}  // namespace blindspot::server
