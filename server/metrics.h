// Server metrics: per-RPC latency histograms and calls by status code,
// recorded for every call (PlannerService, grpc.health.v1, reflection) by a
// gRPC server interceptor, which also stamps every response with the
// replica header. PlannerService::CollectServerStats (planner_service.h)
// reads them into blindspot.v1.ServerStats; RenderPrometheusText turns that
// into the Prometheus text exposition served by metrics_http.h.
//
// RPC names: "/blindspot.v1.PlannerService/Step" is reported as "Step";
// other services keep their service name: "grpc.health.v1.Health/Check",
// "grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo". The
// names are fixed when RpcMetrics is built; a call of any other method
// (e.g. an unimplemented one) counts under kUnknownRpc, so clients cannot
// grow the label set.
//
// Latency: from the interceptor's creation (the call's arrival) to the
// moment its status is handed to the transport (PRE_SEND_STATUS),
// milliseconds, in the buckets kLatencyBucketBoundsMs (a value equal to a
// bound falls in that bound's bucket, as Prometheus' `le`).
//
// Usage:
//   ServerMetrics metrics;  // every RPC this server serves, at zero
//   builder.experimental().SetInterceptorCreators(
//       MakeMetricsInterceptorCreators(&metrics));
//   ... after BuildAndStart, once the port is known:
//   metrics.replica_id().Set("host-a:50051");
//   v1::ServerStats stats;
//   metrics.rpcs().FillRpcStats(&stats);
//   std::string text = RenderPrometheusText(stats);
//
// Cost: recording is lock-free (relaxed atomic adds on the RPC's own
// counters, no allocation beyond gRPC's interceptor object); a snapshot is
// O(RPCs x buckets). Figures read while calls complete may be off by the
// calls completing meanwhile (each counter is read once, not as a set).
//
// Thread safety: RpcMetrics, ReplicaId and ServerMetrics are thread-safe.
#ifndef BLINDSPOT_SERVER_METRICS_H_
#define BLINDSPOT_SERVER_METRICS_H_

#include <grpcpp/support/server_interceptor.h>
#include <grpcpp/support/status.h>

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/string_view.h"
#include "blindspot/v1/planner.pb.h"

namespace blindspot::server {

// The metadata key of the replica header on every response.
inline constexpr char kReplicaHeader[] = "x-blindspot-replica";

// Upper bounds of the latency buckets, milliseconds, increasing: from
// 50 us (a health check on an idle server) to 10 s (a deadline-bound
// import). The last bucket (+Inf) holds everything above 10 s.
inline constexpr std::array<double, 17> kLatencyBucketBoundsMs = {
    0.05, 0.1, 0.25, 0.5, 1,    2.5,  5,    10,   25,
    50,   100, 250,  500, 1000, 2500, 5000, 10000};
// Buckets including the +Inf one.
inline constexpr int kLatencyBuckets =
    static_cast<int>(kLatencyBucketBoundsMs.size()) + 1;

// The RPC name of calls to methods RpcMetrics does not know.
inline constexpr char kUnknownRpc[] = "unknown";

// The bucket of `latency_ms`: the first i with latency_ms <= bound[i], or
// kLatencyBuckets - 1 above the last bound (NaN too). Negative values go to
// bucket 0.
int LatencyBucketIndex(double latency_ms);

// The reported name of a full gRPC method name (see the file comment);
// kUnknownRpc for an empty or malformed one.
std::string RpcNameOf(absl::string_view full_method);

// "/blindspot.v1.PlannerService/<m>" for every method of the service, the
// two grpc.health.v1.Health methods and the reflection method.
std::vector<std::string> ServedMethods();

class RpcMetrics {
 public:
  // Counts the calls of `full_methods` apart (names per RpcNameOf), every
  // other call under kUnknownRpc.
  explicit RpcMetrics(
      const std::vector<std::string>& full_methods = ServedMethods());
  RpcMetrics(const RpcMetrics&) = delete;
  RpcMetrics& operator=(const RpcMetrics&) = delete;
  ~RpcMetrics();

  // The counters of one RPC. Stable for the life of the RpcMetrics.
  class Series;

  // The series of a full method name; the kUnknownRpc one when it is not
  // known (or null). Never null. O(1), no lock.
  Series* FindMethod(const char* full_method) const;
  // The same by reported name ("Step").
  Series* FindRpc(absl::string_view rpc) const;

  // One completed call. `latency_ms` < 0 counts as 0. Lock-free.
  static void Record(Series* series, grpc::StatusCode code, double latency_ms);
  void Record(absl::string_view rpc, grpc::StatusCode code, double latency_ms) {
    Record(FindRpc(rpc), code, latency_ms);
  }

  // Appends one RpcStats per RPC (every known one, called or not; the
  // unknown one only once it was called), sorted by name. calls_by_code
  // lists the codes seen at least once.
  void FillRpcStats(v1::ServerStats* stats) const;

 private:
  std::vector<std::unique_ptr<Series>> series_;  // sorted by name
  Series* unknown_ = nullptr;
  // Immutable after construction (read without a lock).
  absl::flat_hash_map<std::string, Series*> by_method_;
  absl::flat_hash_map<std::string, Series*> by_rpc_;
};

// The replica's id, set once the server knows it (its port may be picked
// at start). Get() is "" until Set(); Set() after the first one is ignored.
class ReplicaId {
 public:
  void Set(std::string id);
  absl::string_view Get() const;

 private:
  std::atomic<bool> claimed_{false};
  std::atomic<bool> ready_{false};
  std::string id_;  // written once, before ready_
};

// What the interceptor writes to and GetServerStats reads.
class ServerMetrics {
 public:
  ServerMetrics() = default;
  explicit ServerMetrics(const std::vector<std::string>& full_methods)
      : rpcs_(full_methods) {}

  RpcMetrics& rpcs() { return rpcs_; }
  const RpcMetrics& rpcs() const { return rpcs_; }
  ReplicaId& replica_id() { return replica_id_; }
  const ReplicaId& replica_id() const { return replica_id_; }

 private:
  RpcMetrics rpcs_;
  ReplicaId replica_id_;
};

// The interceptor factory for ServerBuilder::experimental()
// .SetInterceptorCreators: records each call in `metrics` and adds
// x-blindspot-replica (when the id is set) to its initial metadata.
// `metrics` must outlive the server.
std::vector<
    std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>>
MakeMetricsInterceptorCreators(ServerMetrics* metrics);

// The process's resident set size from /proc/self/statm; 0 when it cannot
// be read.
uint64_t ResidentMemoryBytes();

// The Prometheus text exposition (format 0.0.4) of `stats`: HELP and TYPE
// lines for each family, label values escaped (\\, \", \n):
//   blindspot_rpc_latency_ms{_bucket{rpc,le} cumulative, _sum, _count}
//   blindspot_rpc_calls_total{rpc,code}
//   blindspot_live_vehicles, blindspot_vehicle_map_known_cells{vehicle},
//   blindspot_vehicle_map_memory_bytes{vehicle},
//   blindspot_vehicle_map_revision{vehicle}, blindspot_workers,
//   blindspot_worker_queue_depth, blindspot_resident_memory_bytes,
//   blindspot_uptime_seconds, blindspot_replica_info{replica} 1.
std::string RenderPrometheusText(const v1::ServerStats& stats);

// A label value escaped for the exposition format.
std::string EscapeLabelValue(absl::string_view value);

// The shortest text that parses back to `value` ("0.05", "10000", "+Inf",
// "NaN").
std::string FormatPrometheusDouble(double value);

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_METRICS_H_
