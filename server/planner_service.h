// PlannerService: blindspot.v1.PlannerService (proto/blindspot/v1/
// planner.proto) on gRPC's callback API, over a VehicleRegistry and a
// WorkerPool. PlannerServer (server.h) builds one; tests may too.
//
// Every call has the same shape:
//   routing header check and vehicle lookup (on gRPC's thread, O(1))
//   -> queued on the vehicle's SerialQueue (a worker of the pool)
//   -> deadline / cancellation check: a call that expired or was cancelled
//      while queued does no work (DEADLINE_EXCEEDED / CANCELLED)
//   -> convert and validate the request (convert.h), nothing touched yet
//   -> lock the vehicle, check it was not deleted meanwhile (NOT_FOUND)
//   -> core call(s): a core call that fails leaves the session as it was
//   -> convert the result, fill ComputeTiming
//   -> log a non-OK status (one line, status_convert.h), Finish.
// gRPC's threads never run planning work; the reactor is finished from the
// worker. CreateVehicle and ListVehicles run on the pool directly (they
// have no vehicle queue yet / span all vehicles), and so does
// GetServerStats.
//
// GetServerStats (and the Prometheus text of metrics_http.h, through
// CollectServerStats): the RPC figures of options.metrics (recorded by its
// interceptor, metrics.h), live vehicles, workers and the worker queue,
// resident memory, uptime and the replica id. With include_vehicles each
// vehicle is locked in turn, briefly, to write its window back to the
// octree (SyncOctree, which changes no cell) and read its octree leaves,
// map memory and revision: a cost of one pass over the window and two over
// the octree per vehicle, while that vehicle's calls wait.
//
// Step with sensor data checks the deadline a second time between its map
// update and its planning stage: when the caller gave up there, the map
// update stays applied (exactly as if UpdateMap had been called) and the
// call ends DEADLINE_EXCEEDED / CANCELLED without planning.
//
// Sample intervals (PlanInitial, GetBestCandidate, Step): a negative or
// non-finite sample_interval_s is INVALID_ARGUMENT before anything runs.
// The limit of 100,000 samples can only be checked against the trajectory
// the call produces; when that trajectory is longer than the limit allows
// at the requested interval, the (already applied) result is returned
// without samples rather than failing a call that changed the vehicle.
//
// Maps: ExportMap takes the .bt bytes under the vehicle's lock, then
// streams them without it; chunk_bytes 0 means 1 MiB and larger values are
// cut to fit max_message_bytes. ImportMap collects the chunks on gRPC's
// threads (RESOURCE_EXHAUSTED beyond max_import_bytes), parses them on the
// vehicle's queue without holding its lock, then swaps the map in.
//
// Thread safety: thread-safe; gRPC calls the handlers concurrently.
#ifndef BLINDSPOT_SERVER_PLANNER_SERVICE_H_
#define BLINDSPOT_SERVER_PLANNER_SERVICE_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "blindspot/v1/planner.grpc.pb.h"
#include "core/session/vehicle_session.h"
#include "server/metrics.h"
#include "server/vehicle_registry.h"
#include "server/worker_pool.h"

namespace blindspot::server {

// The metadata key of the routing header.
inline constexpr char kRoutingHeader[] = "x-blindspot-vehicle";

struct PlannerServiceOptions {
  // Points of a cloud / pixels of a depth image above this: OUT_OF_RANGE.
  int64_t max_points_per_frame = 2'000'000;
  // ImportMap: the concatenated chunks above this: RESOURCE_EXHAUSTED.
  int64_t max_import_bytes = int64_t{1} << 30;
  // ExportMap: chunks are at most this minus a small framing margin.
  int64_t max_message_bytes = 16 << 20;
  // A vehicle call without the routing header is FAILED_PRECONDITION.
  bool require_routing_header = false;
  // Parameters of a vehicle where its CreateVehicle config leaves a field
  // unset (validated by the caller).
  session::SessionConfig vehicle_defaults;
  // Persistence: removes a deleted vehicle's stored files; called with the
  // vehicle locked, before it leaves the registry. Null: nothing stored.
  std::function<absl::Status(const std::string& vehicle_id)>
      remove_stored_vehicle;
  // Durability (persistence.h, update log): called with the vehicle
  // locked, after its session accepted a map update (UpdateMap, Step with
  // sensor data) and before the reply; a non-OK status (UNAVAILABLE
  // "update applied but not durable") is the call's. `point_cloud` or
  // `depth_image` is the frame as received (the other is null);
  // `window_origin_before` the map window's origin before the update. Null:
  // nothing is logged.
  std::function<absl::Status(VehicleEntry& entry, double stamp_s,
                             const map::Index3& window_origin_before,
                             const v1::PointCloud* point_cloud,
                             const v1::DepthImage* depth_image)>
      log_map_update;
  // Shared data dir (persistence.h, leases). load_vehicle: a call names a
  // vehicle the registry does not hold: load it (taking its lease), insert
  // it into the registry and return its entry; NOT_FOUND when it is not
  // stored, UNAVAILABLE naming the holder when another replica holds it.
  // Unary calls run it on the worker pool; ExportMap and ImportMap on
  // gRPC's thread (a vehicle's first call on a replica is rarely a map
  // transfer). claim_vehicle: CreateVehicle of an id the registry does not
  // hold: the stored vehicle's entry when it is stored (it then counts as
  // existing), else null after taking the new vehicle's lease; UNAVAILABLE
  // when another replica holds it. Null: NOT_FOUND / create, as without a
  // data dir.
  std::function<absl::StatusOr<std::shared_ptr<VehicleEntry>>(
      const std::string& vehicle_id)>
      load_vehicle;
  std::function<absl::StatusOr<std::shared_ptr<VehicleEntry>>(
      const std::string& vehicle_id)>
      claim_vehicle;
  // GetServerStats: the RPC figures and the replica id. Null: the stats
  // list no RPCs and an empty replica id. Must outlive the service.
  const ServerMetrics* metrics = nullptr;
};

class PlannerService final : public v1::PlannerService::CallbackService {
 public:
  // `registry` and `pool` must outlive the service and every call on it.
  PlannerService(const PlannerServiceOptions& options,
                 VehicleRegistry* registry, WorkerPool* pool);

  grpc::ServerUnaryReactor* CreateVehicle(
      grpc::CallbackServerContext* ctx, const v1::CreateVehicleRequest* request,
      v1::CreateVehicleResponse* response) override;
  grpc::ServerUnaryReactor* GetVehicle(grpc::CallbackServerContext* ctx,
                                       const v1::GetVehicleRequest* request,
                                       v1::Vehicle* response) override;
  grpc::ServerUnaryReactor* UpdateVehicleConfig(
      grpc::CallbackServerContext* ctx,
      const v1::UpdateVehicleConfigRequest* request,
      v1::Vehicle* response) override;
  grpc::ServerUnaryReactor* DeleteVehicle(
      grpc::CallbackServerContext* ctx, const v1::DeleteVehicleRequest* request,
      v1::DeleteVehicleResponse* response) override;
  grpc::ServerUnaryReactor* ListVehicles(
      grpc::CallbackServerContext* ctx, const v1::ListVehiclesRequest* request,
      v1::ListVehiclesResponse* response) override;

  grpc::ServerUnaryReactor* UpdateMap(grpc::CallbackServerContext* ctx,
                                      const v1::UpdateMapRequest* request,
                                      v1::UpdateMapResponse* response) override;
  grpc::ServerUnaryReactor* PlanInitial(
      grpc::CallbackServerContext* ctx, const v1::PlanInitialRequest* request,
      v1::PlanInitialResponse* response) override;
  grpc::ServerUnaryReactor* ClassifyOcclusion(
      grpc::CallbackServerContext* ctx,
      const v1::ClassifyOcclusionRequest* request,
      v1::ClassifyOcclusionResponse* response) override;
  grpc::ServerUnaryReactor* GetBestCandidate(
      grpc::CallbackServerContext* ctx,
      const v1::GetBestCandidateRequest* request,
      v1::GetBestCandidateResponse* response) override;
  grpc::ServerUnaryReactor* Step(grpc::CallbackServerContext* ctx,
                                 const v1::StepRequest* request,
                                 v1::StepResponse* response) override;

  grpc::ServerWriteReactor<v1::MapChunk>* ExportMap(
      grpc::CallbackServerContext* ctx,
      const v1::ExportMapRequest* request) override;
  grpc::ServerReadReactor<v1::ImportMapRequest>* ImportMap(
      grpc::CallbackServerContext* ctx,
      v1::ImportMapResponse* response) override;

  grpc::ServerUnaryReactor* GetServerStats(
      grpc::CallbackServerContext* ctx,
      const v1::GetServerStatsRequest* request,
      v1::ServerStats* response) override;

  // What GetServerStats answers (file comment), on the calling thread:
  // vehicles (sorted by id) only with include_vehicles, and then
  // live_vehicles counts the ones listed; otherwise it is the registry's
  // size. Locks each vehicle in turn (never two at once): must not be
  // called with a vehicle's lock held.
  void CollectServerStats(bool include_vehicles, v1::ServerStats* stats);

  // One call of a vehicle on a worker: deadline checks, the vehicle's lock
  // and the timing of the call. Public for the reactors in the .cc.
  class VehicleCall;

 private:
  class ExportMapReactor;
  class ImportMapReactor;

  using Clock = std::chrono::steady_clock;

  // The shape shared by every unary call of one vehicle (file comment).
  // `work` runs on the vehicle's queue.
  template <typename Request, typename Response>
  grpc::ServerUnaryReactor* RunVehicleCall(
      const char* rpc, grpc::CallbackServerContext* ctx, const Request* request,
      Response* response,
      absl::Status (PlannerService::*work)(VehicleCall&, const Request&,
                                           Response*));

  // Checks the routing header against `vehicle_id`.
  absl::Status CheckRouting(const grpc::CallbackServerContext& ctx,
                            const std::string& vehicle_id) const;
  // ValidateVehicleId, routing, then the registry lookup (NOT_FOUND).
  absl::StatusOr<std::shared_ptr<VehicleEntry>> Resolve(
      const grpc::CallbackServerContext& ctx,
      const std::string& vehicle_id) const;
  // Resolve, then options_.load_vehicle on a miss (on the calling thread).
  absl::StatusOr<std::shared_ptr<VehicleEntry>> ResolveOrLoad(
      const grpc::CallbackServerContext& ctx,
      const std::string& vehicle_id) const;

  // Work of each RPC, on the vehicle's queue.
  absl::Status DoGetVehicle(VehicleCall& call,
                            const v1::GetVehicleRequest& request,
                            v1::Vehicle* response);
  absl::Status DoUpdateVehicleConfig(
      VehicleCall& call, const v1::UpdateVehicleConfigRequest& request,
      v1::Vehicle* response);
  absl::Status DoDeleteVehicle(VehicleCall& call,
                               const v1::DeleteVehicleRequest& request,
                               v1::DeleteVehicleResponse* response);
  absl::Status DoUpdateMap(VehicleCall& call,
                           const v1::UpdateMapRequest& request,
                           v1::UpdateMapResponse* response);
  absl::Status DoPlanInitial(VehicleCall& call,
                             const v1::PlanInitialRequest& request,
                             v1::PlanInitialResponse* response);
  absl::Status DoClassifyOcclusion(VehicleCall& call,
                                   const v1::ClassifyOcclusionRequest& request,
                                   v1::ClassifyOcclusionResponse* response);
  absl::Status DoGetBestCandidate(VehicleCall& call,
                                  const v1::GetBestCandidateRequest& request,
                                  v1::GetBestCandidateResponse* response);
  absl::Status DoStep(VehicleCall& call, const v1::StepRequest& request,
                      v1::StepResponse* response);
  // The map update of UpdateMap and of a Step that carries a frame: `update`
  // applies it to the locked `session` as the "update_map" stage, then
  // options_.log_map_update records it ("log"). `point_cloud` or
  // `depth_image` is the frame as received.
  absl::StatusOr<session::MapUpdateResult> UpdateMapAndLog(
      VehicleCall& call, const session::VehicleSession& session, double stamp_s,
      const v1::PointCloud* point_cloud, const v1::DepthImage* depth_image,
      const std::function<absl::StatusOr<session::MapUpdateResult>()>& update);

  // CreateVehicle on a worker: converts the config, then creates the
  // vehicle or compares with the existing one (on that vehicle's queue).
  void DoCreateVehicle(grpc::CallbackServerContext* ctx,
                       grpc::ServerUnaryReactor* reactor,
                       const v1::CreateVehicleRequest* request,
                       v1::CreateVehicleResponse* response, int attempt);
  // Compares the requested config with an existing vehicle's (on its
  // queue); retries DoCreateVehicle when the entry was deleted meanwhile.
  void CompareWithExisting(grpc::CallbackServerContext* ctx,
                           grpc::ServerUnaryReactor* reactor,
                           const v1::CreateVehicleRequest* request,
                           v1::CreateVehicleResponse* response,
                           std::shared_ptr<VehicleEntry> entry,
                           v1::VehicleConfig requested, int attempt);

  const PlannerServiceOptions options_;
  VehicleRegistry* const registry_;
  WorkerPool* const pool_;
  const Clock::time_point start_ = Clock::now();  // for uptime_s
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_PLANNER_SERVICE_H_
