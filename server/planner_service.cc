#include "server/planner_service.h"

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "convert/convert.h"
#include "server/status_convert.h"

namespace blindspot::server {

// The wire conversions (convert/convert.h).
using convert::CheckSampleInterval;
using convert::FirstDifference;
using convert::FirstMapField;
using convert::FrameLimits;
using convert::FromProto;
using convert::OwnedSensorFrame;
using convert::StatusOf;
using convert::ToProto;
using convert::ToSensorFrame;
using convert::ToSessionConfig;
namespace {

#define BLINDSPOT_RETURN_IF_ERROR(expr)       \
  do {                                        \
    if (absl::Status _s = (expr); !_s.ok()) { \
      return _s;                              \
    }                                         \
  } while (false)

constexpr int64_t kDefaultChunkBytes = 1 << 20;
// Room for the MapChunk fields around the data in one message.
constexpr int64_t kChunkFramingBytes = 1024;
// CreateVehicle retries when the vehicle it found was deleted meanwhile.
constexpr int kMaxCreateAttempts = 4;

double Ms(std::chrono::steady_clock::duration d) {
  return std::chrono::duration<double, std::milli>(d).count();
}

// DEADLINE_EXCEEDED / CANCELLED for a call that expired or was cancelled
// before it started (calls without a vehicle queue).
absl::Status CheckStarted(grpc::CallbackServerContext& ctx) {
  if (std::chrono::system_clock::now() >= ctx.deadline()) {
    return absl::DeadlineExceededError(
        "the call's deadline passed before it started; nothing was done");
  }
  if (ctx.IsCancelled()) {
    return absl::CancelledError(
        "the caller cancelled before the call started; nothing was done");
  }
  return absl::OkStatus();
}

void FinishUnary(const char* rpc, const std::string& vehicle_id,
                 grpc::ServerUnaryReactor* reactor,
                 const absl::Status& status) {
  LogIfError(rpc, vehicle_id, status);
  reactor->Finish(ToGrpcStatus(status));
}

std::string FormatVec(const Eigen::Vector3d& v) {
  return absl::StrFormat("(%g, %g, %g)", v.x(), v.y(), v.z());
}

// The sensor oneof of an UpdateMap / Step request; false when unset.
template <typename Request>
absl::StatusOr<bool> ConvertSensor(const Request& request,
                                   const FrameLimits& limits,
                                   OwnedSensorFrame* frame) {
  switch (request.sensor_case()) {
    case Request::kPointCloud:
      BLINDSPOT_RETURN_IF_ERROR(
          ToSensorFrame(request.point_cloud(), limits, frame));
      return true;
    case Request::kDepthImage:
      BLINDSPOT_RETURN_IF_ERROR(
          ToSensorFrame(request.depth_image(), limits, frame));
      return true;
    default:
      return false;
  }
}

// The vehicle's active trajectory (if any) with samples when the interval
// asks for them and the sample limit allows it (planner_service.h).
void FillActiveTrajectory(const session::VehicleSession& session,
                          double sample_interval_s, v1::Trajectory* out) {
  const trajectory::PiecewiseTrajectory* active = session.active_trajectory();
  if (active == nullptr) return;
  double interval = sample_interval_s;
  if (interval > 0.0 &&
      !CheckSampleInterval(interval, active->Duration(), "sample_interval_s")
           .ok()) {
    interval = 0.0;
  }
  ToProto(*active, session.active_start_stamp_s(), session.active_id(),
          interval, out);
}

void FillVehicle(const std::string& vehicle_id,
                 const session::VehicleSession& session, int history_limit,
                 v1::Vehicle* out) {
  out->set_vehicle_id(vehicle_id);
  *out->mutable_config() = ToProto(session.config());
  *out->mutable_status() = StatusOf(session);
  if (history_limit > 0) {
    const auto& history = session.history();
    const size_t n = std::min<size_t>(history.size(), history_limit);
    for (size_t i = history.size() - n; i < history.size(); ++i) {
      *out->add_history() = ToProto(history[i]);
    }
  }
}

// Parses .bt bytes into a map built with `config` (resampled to its
// resolution).
absl::StatusOr<map::OccupancyMap> ParseBt(
    const std::string& data, const map::OccupancyMapConfig& config) {
  absl::StatusOr<map::OccupancyMap> map =
      map::OccupancyMap::FromBtBytes(data, config);
  if (!map.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("data is not an OctoMap .bt (", data.size(),
                     " bytes received): ", map.status().message()));
  }
  return map;
}

uint64_t CountOccupiedLeaves(map::OccupancyMap& map) {
  const octomap::OcTree& tree = map.octree();
  uint64_t n = 0;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (tree.isNodeOccupied(*it)) ++n;
  }
  return n;
}

}  // namespace

// ------------------------------------------------------------ VehicleCall

class PlannerService::VehicleCall {
 public:
  VehicleCall(grpc::CallbackServerContext* ctx,
              std::shared_ptr<VehicleEntry> entry, Clock::time_point arrival)
      : ctx_(ctx), entry_(std::move(entry)), arrival_(arrival) {}
  ~VehicleCall() { Unlock(); }
  VehicleCall(const VehicleCall&) = delete;
  VehicleCall& operator=(const VehicleCall&) = delete;

  const std::string& vehicle_id() const { return entry_->id; }
  VehicleEntry& entry() { return *entry_; }
  const std::shared_ptr<VehicleEntry>& shared_entry() { return entry_; }

  // DEADLINE_EXCEEDED when the call's deadline has passed, CANCELLED when
  // the caller cancelled it; `where` says which work was skipped.
  absl::Status CheckAlive(const char* where = "the call started") const {
    if (std::chrono::system_clock::now() >= ctx_->deadline()) {
      return absl::DeadlineExceededError(absl::StrCat(
          "the call's deadline passed before ", where, "; nothing was done"));
    }
    if (ctx_->IsCancelled()) {
      return absl::CancelledError(absl::StrCat("the caller cancelled before ",
                                               where, "; nothing was done"));
    }
    return absl::OkStatus();
  }

  // Locks the vehicle (until Unlock() or destruction) and returns its
  // session; NOT_FOUND when it was deleted meanwhile, DEADLINE_EXCEEDED /
  // CANCELLED when the caller gave up while this call waited (unlocked
  // then). May be called again after Unlock().
  absl::StatusOr<session::VehicleSession*> Lock()
      ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (!locked_) {
      entry_->mu.Lock();
      locked_ = true;
      if (!locked_at_) locked_at_ = Clock::now();
    }
    if (entry_->deleted) {
      Unlock();
      return absl::NotFoundError(
          absl::StrCat("vehicle '", entry_->id, "' not found (deleted)"));
    }
    if (entry_->released) {
      Unlock();
      return absl::UnavailableError(absl::StrCat(
          "vehicle '", entry_->id,
          "' was given up by this replica (idle) while this call waited; "
          "nothing was done: retry"));
    }
    if (absl::Status s = CheckAlive("the vehicle was free"); !s.ok()) {
      Unlock();
      return s;
    }
    return entry_->session.get();
  }

  // Whether the vehicle is locked and its map owes a write-back
  // (session::VehicleSession::WriteBackMap).
  bool MapWriteBackOwed() const ABSL_NO_THREAD_SAFETY_ANALYSIS {
    return locked_ && entry_->session != nullptr &&
           entry_->session->MapWriteBackOwed();
  }

  void Unlock() ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (locked_) {
      entry_->mu.Unlock();
      locked_ = false;
    }
  }

  // Times one stage: `auto t = call.Stage("plan");` until t goes out of
  // scope.
  class StageTimer {
   public:
    StageTimer(VehicleCall* call, const char* name)
        : call_(call), name_(name), start_(Clock::now()) {}
    ~StageTimer() { call_->AddStage(name_, Clock::now() - start_); }
    StageTimer(const StageTimer&) = delete;
    StageTimer& operator=(const StageTimer&) = delete;

   private:
    VehicleCall* call_;
    const char* name_;
    Clock::time_point start_;
  };
  StageTimer Stage(const char* name) { return StageTimer(this, name); }

  // queue_ms: arrival until the vehicle's lock was held, less the
  // conversion done before locking; compute_ms: the rest until now.
  void FillTiming(v1::ComputeTiming* timing) const {
    const Clock::time_point now = Clock::now();
    const Clock::time_point locked = locked_at_.value_or(now);
    timing->set_queue_ms(std::max(0.0, Ms(locked - arrival_) - pre_lock_ms_));
    timing->set_compute_ms(Ms(now - locked) + pre_lock_ms_);
    for (const auto& [name, ms] : stages_) {
      v1::StageTime* stage = timing->add_stages();
      stage->set_stage(name);
      stage->set_compute_ms(ms);
    }
  }

 private:
  // A stage timed twice (convert: the request, then the response) is
  // reported once, with the total.
  void AddStage(const char* name, Clock::duration d) {
    const double ms = Ms(d);
    auto same = std::find_if(stages_.begin(), stages_.end(),
                             [name](const auto& s) { return s.first == name; });
    if (same == stages_.end()) {
      stages_.emplace_back(name, ms);
    } else {
      same->second += ms;
    }
    if (!locked_at_) pre_lock_ms_ += ms;
  }

  grpc::CallbackServerContext* const ctx_;
  const std::shared_ptr<VehicleEntry> entry_;
  const Clock::time_point arrival_;
  bool locked_ = false;
  std::optional<Clock::time_point> locked_at_;
  double pre_lock_ms_ = 0.0;
  std::vector<std::pair<std::string, double>> stages_;
};

// ---------------------------------------------------------------- service

PlannerService::PlannerService(const PlannerServiceOptions& options,
                               VehicleRegistry* registry, WorkerPool* pool)
    : options_(options), registry_(registry), pool_(pool) {}

absl::Status PlannerService::CheckRouting(
    const grpc::CallbackServerContext& ctx,
    const std::string& vehicle_id) const {
  const auto& metadata = ctx.client_metadata();
  auto [begin, end] = metadata.equal_range(kRoutingHeader);
  if (begin == end) {
    if (!options_.require_routing_header) return absl::OkStatus();
    return absl::FailedPreconditionError(
        absl::StrCat("header ", kRoutingHeader,
                     " is required by this server (require_routing_header); "
                     "set it to the vehicle_id '",
                     vehicle_id, "'"));
  }
  for (auto it = begin; it != end; ++it) {
    const std::string value(it->second.data(), it->second.size());
    if (value != vehicle_id) {
      return absl::FailedPreconditionError(absl::StrCat(
          "header ", kRoutingHeader, " is '", absl::CHexEscape(value),
          "' but the request's vehicle_id is '", vehicle_id,
          "': they must be equal"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<VehicleEntry>> PlannerService::Resolve(
    const grpc::CallbackServerContext& ctx,
    const std::string& vehicle_id) const {
  BLINDSPOT_RETURN_IF_ERROR(ValidateVehicleId(vehicle_id));
  BLINDSPOT_RETURN_IF_ERROR(CheckRouting(ctx, vehicle_id));
  std::shared_ptr<VehicleEntry> entry = registry_->Find(vehicle_id);
  if (entry == nullptr) {
    return absl::NotFoundError(
        absl::StrCat("vehicle '", vehicle_id, "' not found"));
  }
  entry->last_call_ns.store(absl::GetCurrentTimeNanos());
  return entry;
}

absl::StatusOr<std::shared_ptr<VehicleEntry>> PlannerService::ResolveOrLoad(
    const grpc::CallbackServerContext& ctx,
    const std::string& vehicle_id) const {
  absl::StatusOr<std::shared_ptr<VehicleEntry>> entry =
      Resolve(ctx, vehicle_id);
  if (entry.ok() || !absl::IsNotFound(entry.status()) ||
      !options_.load_vehicle) {
    return entry;
  }
  return options_.load_vehicle(vehicle_id);
}

namespace {

// The calls whose answer flies a vehicle run before map updates and
// lifecycle calls of other vehicles (WorkerPool::Priority).
// Planning calls, and the lifecycle calls that bracket them (rare and
// short: a CreateVehicle served late under load made every call of the new
// vehicle fail NOT_FOUND; a late DeleteVehicle holds its map), run before
// map updates and the rest.
WorkerPool::Priority PriorityOf(absl::string_view rpc) {
  return rpc == "Step" || rpc == "PlanInitial" || rpc == "ClassifyOcclusion" ||
                 rpc == "GetBestCandidate" || rpc == "CreateVehicle" ||
                 rpc == "DeleteVehicle"
             ? WorkerPool::Priority::kPlanning
             : WorkerPool::Priority::kNormal;
}

}  // namespace

template <typename Request, typename Response>
grpc::ServerUnaryReactor* PlannerService::RunVehicleCall(
    const char* rpc, grpc::CallbackServerContext* ctx, const Request* request,
    Response* response,
    absl::Status (PlannerService::*work)(VehicleCall&, const Request&,
                                         Response*)) {
  const Clock::time_point arrival = Clock::now();
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  absl::StatusOr<std::shared_ptr<VehicleEntry>> entry =
      Resolve(*ctx, request->vehicle_id());
  auto run = [this, rpc, ctx, request, response, work, reactor,
              arrival](std::shared_ptr<VehicleEntry> e) {
    SerialQueue& queue = *e->queue;
    queue.Submit(
        [this, rpc, ctx, request, response, work, reactor, e = std::move(e),
         arrival] {
          absl::Status status;
          bool write_back = false;
          {
            VehicleCall call(ctx, e, arrival);
            status = call.CheckAlive();
            if (status.ok()) status = (this->*work)(call, *request, response);
            write_back = call.MapWriteBackOwed();
          }  // unlocks the vehicle before finishing
          FinishUnary(rpc, e->id, reactor, status);
          // The map write-back an update left owed, after the reply, in
          // this turn, unless a planning call of the vehicle waits: then
          // after that call's reply (a Step that arrived with the frame
          // does not wait for it), or first thing in the next update. (As
          // a task of its own it cost a queued Step a second wait for a
          // worker: the 10 ms ramp fell from 45 to 25 vehicles.)
          if (write_back && !e->queue->PlanningQueued()) {
            absl::MutexLock lock(&e->mu);
            if (!e->deleted && !e->released && e->session) {
              e->session->WriteBackMap();
            }
          }
        },
        PriorityOf(rpc));
  };
  if (!entry.ok() && absl::IsNotFound(entry.status()) &&
      options_.load_vehicle) {
    // Not held here: load it from the shared data dir, on a worker.
    if (pool_->Submit([this, rpc, request, reactor, run] {
          absl::StatusOr<std::shared_ptr<VehicleEntry>> loaded =
              options_.load_vehicle(request->vehicle_id());
          if (!loaded.ok()) {
            FinishUnary(rpc, request->vehicle_id(), reactor, loaded.status());
            return;
          }
          run(*std::move(loaded));
        })) {
      return reactor;
    }
    entry = absl::UnavailableError("the server is shutting down");
  }
  if (!entry.ok()) {
    FinishUnary(rpc, request->vehicle_id(), reactor, entry.status());
    return reactor;
  }
  run(*std::move(entry));
  return reactor;
}

// -------------------------------------------------------------- lifecycle

grpc::ServerUnaryReactor* PlannerService::CreateVehicle(
    grpc::CallbackServerContext* ctx, const v1::CreateVehicleRequest* request,
    v1::CreateVehicleResponse* response) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  absl::Status status = ValidateVehicleId(request->vehicle_id());
  if (status.ok()) status = CheckRouting(*ctx, request->vehicle_id());
  if (status.ok() && !pool_->Submit(
                         [this, ctx, reactor, request, response] {
                           DoCreateVehicle(ctx, reactor, request, response,
                                           /*attempt=*/0);
                         },
                         PriorityOf("CreateVehicle"))) {
    status = absl::UnavailableError("the server is shutting down");
  }
  if (!status.ok()) {
    FinishUnary("CreateVehicle", request->vehicle_id(), reactor, status);
  }
  return reactor;
}

void PlannerService::DoCreateVehicle(grpc::CallbackServerContext* ctx,
                                     grpc::ServerUnaryReactor* reactor,
                                     const v1::CreateVehicleRequest* request,
                                     v1::CreateVehicleResponse* response,
                                     int attempt) {
  const std::string& id = request->vehicle_id();
  auto finish = [&](const absl::Status& s) {
    FinishUnary("CreateVehicle", id, reactor, s);
  };
  if (absl::Status started = CheckStarted(*ctx); !started.ok()) {
    return finish(started);
  }
  absl::StatusOr<session::SessionConfig> config =
      ToSessionConfig(request->config(), options_.vehicle_defaults);
  if (!config.ok()) return finish(config.status());
  v1::VehicleConfig requested = ToProto(*config);

  std::shared_ptr<VehicleEntry> existing = registry_->Find(id);
  if (existing == nullptr) {
    if (registry_->size() >= registry_->max_vehicles()) {
      return finish(absl::ResourceExhaustedError(absl::StrCat(
          "the server holds ", registry_->max_vehicles(),
          " vehicles, its limit (max_vehicles): delete one first")));
    }
    if (options_.claim_vehicle) {
      // Stored (here or by another replica): it exists; else its lease.
      absl::StatusOr<std::shared_ptr<VehicleEntry>> claimed =
          options_.claim_vehicle(id);
      if (!claimed.ok()) return finish(claimed.status());
      existing = *std::move(claimed);
    }
  }
  if (existing == nullptr) {
    absl::StatusOr<std::unique_ptr<session::VehicleSession>> session =
        session::VehicleSession::Create(*config);
    if (!session.ok()) return finish(session.status());
    auto entry = std::make_shared<VehicleEntry>(id, *std::move(session), pool_);
    absl::StatusOr<VehicleRegistry::Inserted> inserted =
        registry_->Insert(entry);
    if (!inserted.ok()) return finish(inserted.status());
    if (inserted->inserted) {
      {
        absl::MutexLock lock(&entry->mu);
        FillVehicle(id, *entry->session, 0, response->mutable_vehicle());
      }
      response->set_created(true);
      return finish(absl::OkStatus());
    }
    existing = inserted->entry;  // created concurrently by another call
  }
  SerialQueue& queue = *existing->queue;
  queue.Submit(
      [this, ctx, reactor, request, response, existing,
       requested = std::move(requested), attempt]() mutable {
        CompareWithExisting(ctx, reactor, request, response,
                            std::move(existing), std::move(requested), attempt);
      },
      PriorityOf("CreateVehicle"));
}

void PlannerService::CompareWithExisting(
    grpc::CallbackServerContext* ctx, grpc::ServerUnaryReactor* reactor,
    const v1::CreateVehicleRequest* request,
    v1::CreateVehicleResponse* response, std::shared_ptr<VehicleEntry> entry,
    v1::VehicleConfig requested, int attempt) {
  const std::string& id = request->vehicle_id();
  absl::Status status;
  bool deleted = false;
  {
    absl::MutexLock lock(&entry->mu);
    deleted = entry->deleted;
    if (!deleted) {
      const v1::VehicleConfig current = ToProto(entry->session->config());
      if (std::optional<std::string> field =
              FirstDifference(requested, current)) {
        status = absl::AlreadyExistsError(
            absl::StrCat("vehicle '", id,
                         "' exists with a different config: config.", *field,
                         " differs (delete it first, or change it with "
                         "UpdateVehicleConfig)"));
      } else {
        FillVehicle(id, *entry->session, 0, response->mutable_vehicle());
        response->set_created(false);
      }
    }
  }
  if (!deleted) {
    FinishUnary("CreateVehicle", id, reactor, status);
    return;
  }
  // Deleted after we found it: create it anew.
  if (attempt + 1 >= kMaxCreateAttempts) {
    FinishUnary("CreateVehicle", id, reactor,
                absl::AbortedError(absl::StrCat(
                    "vehicle '", id,
                    "' was deleted and created concurrently; try again")));
    return;
  }
  DoCreateVehicle(ctx, reactor, request, response, attempt + 1);
}

grpc::ServerUnaryReactor* PlannerService::GetVehicle(
    grpc::CallbackServerContext* ctx, const v1::GetVehicleRequest* request,
    v1::Vehicle* response) {
  return RunVehicleCall("GetVehicle", ctx, request, response,
                        &PlannerService::DoGetVehicle);
}

absl::Status PlannerService::DoGetVehicle(VehicleCall& call,
                                          const v1::GetVehicleRequest& request,
                                          v1::Vehicle* response) {
  if (request.history_limit() < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "history_limit must be >= 0, not ", request.history_limit()));
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  FillVehicle(call.vehicle_id(), **session, request.history_limit(), response);
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::UpdateVehicleConfig(
    grpc::CallbackServerContext* ctx,
    const v1::UpdateVehicleConfigRequest* request, v1::Vehicle* response) {
  return RunVehicleCall("UpdateVehicleConfig", ctx, request, response,
                        &PlannerService::DoUpdateVehicleConfig);
}

absl::Status PlannerService::DoUpdateVehicleConfig(
    VehicleCall& call, const v1::UpdateVehicleConfigRequest& request,
    v1::Vehicle* response) {
  if (std::optional<std::string> field = FirstMapField(request.config())) {
    return absl::FailedPreconditionError(absl::StrCat(
        "config.", *field,
        ": the map section is fixed once the vehicle exists (delete and "
        "re-create the vehicle to change it)"));
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  absl::StatusOr<session::SessionConfig> config =
      ToSessionConfig(request.config(), (*session)->config());
  if (!config.ok()) return config.status();
  BLINDSPOT_RETURN_IF_ERROR((*session)->Reconfigure(*config));
  VehicleEntry& entry = call.entry();
  entry.mu.AssertHeld();
  ++entry.edits;
  FillVehicle(call.vehicle_id(), **session, 0, response);
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::DeleteVehicle(
    grpc::CallbackServerContext* ctx, const v1::DeleteVehicleRequest* request,
    v1::DeleteVehicleResponse* response) {
  return RunVehicleCall("DeleteVehicle", ctx, request, response,
                        &PlannerService::DoDeleteVehicle);
}

absl::Status PlannerService::DoDeleteVehicle(
    VehicleCall& call, const v1::DeleteVehicleRequest& /*request*/,
    v1::DeleteVehicleResponse* /*response*/) {
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  VehicleEntry& entry = call.entry();
  entry.mu.AssertHeld();
  if (options_.remove_stored_vehicle) {
    BLINDSPOT_RETURN_IF_ERROR(options_.remove_stored_vehicle(entry.id));
  }
  entry.deleted = true;  // later calls of this entry fail NOT_FOUND
  registry_->Remove(call.shared_entry());
  // Freeing the map (the octree's nodes, the window) takes milliseconds;
  // it runs behind the planning calls, as a normal task, not in this
  // planning-priority turn.
  std::shared_ptr<session::VehicleSession> freed = std::move(entry.session);
  if (!pool_->Submit([freed]() mutable { freed.reset(); })) {
    freed.reset();  // shutting down: here
  }
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::ListVehicles(
    grpc::CallbackServerContext* ctx, const v1::ListVehiclesRequest* /*req*/,
    v1::ListVehiclesResponse* response) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  const bool queued = pool_->Submit([this, ctx, reactor, response] {
    absl::Status status = CheckStarted(*ctx);
    if (status.ok()) {
      for (const std::shared_ptr<VehicleEntry>& entry : registry_->All()) {
        absl::MutexLock lock(&entry->mu);
        if (entry->deleted) continue;
        FillVehicle(entry->id, *entry->session, 0, response->add_vehicles());
      }
    }
    FinishUnary("ListVehicles", "-", reactor, status);
  });
  if (!queued) {
    FinishUnary("ListVehicles", "-", reactor,
                absl::UnavailableError("the server is shutting down"));
  }
  return reactor;
}

// ------------------------------------------------------------- operations

grpc::ServerUnaryReactor* PlannerService::GetServerStats(
    grpc::CallbackServerContext* ctx, const v1::GetServerStatsRequest* request,
    v1::ServerStats* response) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  const bool queued = pool_->Submit([this, ctx, reactor, request, response] {
    absl::Status status = CheckStarted(*ctx);
    if (status.ok()) CollectServerStats(request->include_vehicles(), response);
    FinishUnary("GetServerStats", "-", reactor, status);
  });
  if (!queued) {
    FinishUnary("GetServerStats", "-", reactor,
                absl::UnavailableError("the server is shutting down"));
  }
  return reactor;
}

void PlannerService::CollectServerStats(bool include_vehicles,
                                        v1::ServerStats* stats) {
  if (options_.metrics != nullptr) {
    stats->set_replica_id(std::string(options_.metrics->replica_id().Get()));
    options_.metrics->rpcs().FillRpcStats(stats);
  }
  stats->set_uptime_s(
      std::chrono::duration<double>(Clock::now() - start_).count());
  if (include_vehicles) {
    for (const std::shared_ptr<VehicleEntry>& entry : registry_->All()) {
      absl::MutexLock lock(&entry->mu);
      if (entry->deleted) continue;
      map::OccupancyMap& map = entry->session->mutable_map();
      map.SyncOctree();  // the window's cells count as known too
      v1::VehicleStats* vehicle = stats->add_vehicles();
      vehicle->set_vehicle_id(entry->id);
      vehicle->set_map_known_cells(map.KnownLeaves());
      vehicle->set_map_memory_bytes(map.MemoryBytes());
      vehicle->set_map_revision(map.revision());
    }
    stats->set_live_vehicles(stats->vehicles_size());
  } else {
    stats->set_live_vehicles(registry_->size());
  }
  stats->set_workers(pool_->num_threads());
  stats->set_worker_queue_depth(pool_->queued());
  stats->set_resident_memory_bytes(ResidentMemoryBytes());
}

// --------------------------------------------------------------- planning

grpc::ServerUnaryReactor* PlannerService::UpdateMap(
    grpc::CallbackServerContext* ctx, const v1::UpdateMapRequest* request,
    v1::UpdateMapResponse* response) {
  return RunVehicleCall("UpdateMap", ctx, request, response,
                        &PlannerService::DoUpdateMap);
}

absl::Status PlannerService::DoUpdateMap(VehicleCall& call,
                                         const v1::UpdateMapRequest& request,
                                         v1::UpdateMapResponse* response) {
  OwnedSensorFrame frame;
  {
    auto stage = call.Stage("convert");
    absl::StatusOr<bool> has_frame = ConvertSensor(
        request, FrameLimits{options_.max_points_per_frame}, &frame);
    if (!has_frame.ok()) return has_frame.status();
    if (!*has_frame) {
      return absl::InvalidArgumentError(
          "sensor: one of point_cloud or depth_image is required");
    }
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  const absl::StatusOr<session::MapUpdateResult> update = UpdateMapAndLog(
      call, **session, request.stamp_s(),
      request.has_point_cloud() ? &request.point_cloud() : nullptr,
      request.has_depth_image() ? &request.depth_image() : nullptr,
      [&] { return (*session)->UpdateMap(frame.frame(), request.stamp_s()); });
  if (!update.ok()) return update.status();
  {
    auto stage = call.Stage("convert");
    *response->mutable_update() = ToProto(*update);
  }
  call.FillTiming(response->mutable_timing());
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::PlanInitial(
    grpc::CallbackServerContext* ctx, const v1::PlanInitialRequest* request,
    v1::PlanInitialResponse* response) {
  return RunVehicleCall("PlanInitial", ctx, request, response,
                        &PlannerService::DoPlanInitial);
}

absl::Status PlannerService::DoPlanInitial(
    VehicleCall& call, const v1::PlanInitialRequest& request,
    v1::PlanInitialResponse* response) {
  absl::StatusOr<session::VehicleState> state;
  absl::StatusOr<Eigen::Vector3d> goal;
  {
    auto stage = call.Stage("convert");
    state = FromProto(request.state(), "state");
    if (!state.ok()) return state.status();
    goal = FromProto(request.goal_m(), "goal_m");
    if (!goal.ok()) return goal.status();
    BLINDSPOT_RETURN_IF_ERROR(CheckSampleInterval(request.sample_interval_s(),
                                                  0.0, "sample_interval_s"));
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  const Eigen::AlignedBox3d& bounds = (*session)->config().map.bounds_m;
  if (!bounds.isEmpty() && !bounds.contains(*goal)) {
    return absl::OutOfRangeError(
        absl::StrCat("goal_m ", FormatVec(*goal), " is outside the map bounds ",
                     FormatVec(bounds.min()), " - ", FormatVec(bounds.max())));
  }
  absl::StatusOr<session::PlanResult> plan;
  {
    auto stage = call.Stage("plan");
    plan = (*session)->PlanInitial(*state, *goal);
  }
  if (!plan.ok()) return plan.status();
  {
    auto stage = call.Stage("convert");
    FillActiveTrajectory(**session, request.sample_interval_s(),
                         response->mutable_trajectory());
    *response->mutable_plan() = ToProto(plan->plan);
  }
  call.FillTiming(response->mutable_timing());
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::ClassifyOcclusion(
    grpc::CallbackServerContext* ctx,
    const v1::ClassifyOcclusionRequest* request,
    v1::ClassifyOcclusionResponse* response) {
  return RunVehicleCall("ClassifyOcclusion", ctx, request, response,
                        &PlannerService::DoClassifyOcclusion);
}

absl::Status PlannerService::DoClassifyOcclusion(
    VehicleCall& call, const v1::ClassifyOcclusionRequest& request,
    v1::ClassifyOcclusionResponse* response) {
  absl::StatusOr<session::VehicleState> state;
  {
    auto stage = call.Stage("convert");
    state = FromProto(request.state(), "state");
    if (!state.ok()) return state.status();
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  absl::StatusOr<session::ClassifyResult> result;
  {
    auto stage = call.Stage("classify");
    result = (*session)->ClassifyOcclusion(*state);
  }
  if (!result.ok()) return result.status();
  {
    auto stage = call.Stage("convert");
    *response->mutable_occlusion() = ToProto(result->occlusion);
    response->set_trajectory_start_stamp_s(result->trajectory_start_stamp_s);
    response->set_candidates_created(result->candidates_created);
    if (result->candidates_created && (*session)->candidates()) {
      *response->mutable_candidates() = ToProto(*(*session)->candidates());
    }
    response->set_note(result->note);
  }
  call.FillTiming(response->mutable_timing());
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::GetBestCandidate(
    grpc::CallbackServerContext* ctx,
    const v1::GetBestCandidateRequest* request,
    v1::GetBestCandidateResponse* response) {
  return RunVehicleCall("GetBestCandidate", ctx, request, response,
                        &PlannerService::DoGetBestCandidate);
}

absl::Status PlannerService::DoGetBestCandidate(
    VehicleCall& call, const v1::GetBestCandidateRequest& request,
    v1::GetBestCandidateResponse* response) {
  absl::StatusOr<session::VehicleState> state;
  {
    auto stage = call.Stage("convert");
    state = FromProto(request.state(), "state");
    if (!state.ok()) return state.status();
    BLINDSPOT_RETURN_IF_ERROR(CheckSampleInterval(request.sample_interval_s(),
                                                  0.0, "sample_interval_s"));
  }
  absl::StatusOr<session::VehicleSession*> session = call.Lock();
  if (!session.ok()) return session.status();
  absl::StatusOr<session::CandidateDecision> decision;
  {
    auto stage = call.Stage("decide");
    decision = (*session)->GetBestCandidate(*state);
  }
  if (!decision.ok()) return decision.status();
  {
    auto stage = call.Stage("convert");
    if (decision->candidates) {
      *response->mutable_candidates() = ToProto(*decision->candidates);
    }
    *response->mutable_decision() = ToProto(*decision);
    FillActiveTrajectory(**session, request.sample_interval_s(),
                         response->mutable_trajectory());
  }
  call.FillTiming(response->mutable_timing());
  return absl::OkStatus();
}

grpc::ServerUnaryReactor* PlannerService::Step(grpc::CallbackServerContext* ctx,
                                               const v1::StepRequest* request,
                                               v1::StepResponse* response) {
  return RunVehicleCall("Step", ctx, request, response,
                        &PlannerService::DoStep);
}

absl::Status PlannerService::DoStep(VehicleCall& call,
                                    const v1::StepRequest& request,
                                    v1::StepResponse* response) {
  absl::StatusOr<session::VehicleState> state;
  OwnedSensorFrame frame;
  bool has_frame = false;
  {
    auto stage = call.Stage("convert");
    state = FromProto(request.state(), "state");
    if (!state.ok()) return state.status();
    BLINDSPOT_RETURN_IF_ERROR(CheckSampleInterval(request.sample_interval_s(),
                                                  0.0, "sample_interval_s"));
    absl::StatusOr<bool> converted = ConvertSensor(
        request, FrameLimits{options_.max_points_per_frame}, &frame);
    if (!converted.ok()) return converted.status();
    has_frame = *converted;
  }
  absl::StatusOr<session::VehicleSession*> locked = call.Lock();
  if (!locked.ok()) return locked.status();
  session::VehicleSession& session = **locked;
  if (has_frame) {
    // The session's two halves of a step with a frame, apart so that the
    // deadline is checked between the map update and the planning.
    const absl::StatusOr<session::MapUpdateResult> update = UpdateMapAndLog(
        call, session, state->stamp_s,
        request.has_point_cloud() ? &request.point_cloud() : nullptr,
        request.has_depth_image() ? &request.depth_image() : nullptr,
        [&] { return session.UpdateMapForStep(frame.frame(), *state); });
    if (!update.ok()) return update.status();
    *response->mutable_map_update() = ToProto(*update);
    BLINDSPOT_RETURN_IF_ERROR(call.CheckAlive(
        "the planning stage (the map update of this step is applied)"));
  }
  absl::StatusOr<session::StepResult> step;
  {
    auto stage = call.Stage("step");
    step = session.Step(nullptr, *state);
  }
  if (!step.ok()) return step.status();
  {
    auto stage = call.Stage("convert");
    double interval = request.sample_interval_s();
    if (interval > 0.0 &&
        !CheckSampleInterval(interval, step->trajectory.Duration(),
                             "sample_interval_s")
             .ok()) {
      interval = 0.0;
    }
    ToProto(step->trajectory, step->trajectory_start_stamp_s,
            step->trajectory_id, interval, response->mutable_trajectory());
    if (step->occlusion) {
      *response->mutable_occlusion() = ToProto(*step->occlusion);
    }
    if (step->candidate_decision) {
      *response->mutable_decision() = ToProto(*step->candidate_decision);
    }
    if (session.candidates()) {
      *response->mutable_candidates() = ToProto(*session.candidates());
    }
    for (const session::DecisionRecord& record : step->decisions) {
      *response->add_decisions() = ToProto(record);
    }
    response->set_goal_reached(step->goal_reached);
    *response->mutable_counters() = ToProto(session.counters());
  }
  call.FillTiming(response->mutable_timing());
  return absl::OkStatus();
}

absl::StatusOr<session::MapUpdateResult> PlannerService::UpdateMapAndLog(
    VehicleCall& call, const session::VehicleSession& session, double stamp_s,
    const v1::PointCloud* point_cloud, const v1::DepthImage* depth_image,
    const std::function<absl::StatusOr<session::MapUpdateResult>()>& update) {
  const map::Index3 window_origin_before = session.map().window().origin();
  absl::StatusOr<session::MapUpdateResult> result;
  {
    auto stage = call.Stage("update_map");
    result = update();
  }
  if (!result.ok()) return result.status();
  if (options_.log_map_update) {
    auto stage = call.Stage("log");
    BLINDSPOT_RETURN_IF_ERROR(options_.log_map_update(
        call.entry(), stamp_s, window_origin_before, point_cloud, depth_image));
  }
  return result;
}

// -------------------------------------------------------------------- maps

class PlannerService::ExportMapReactor
    : public grpc::ServerWriteReactor<v1::MapChunk> {
 public:
  ExportMapReactor(PlannerService* service, grpc::CallbackServerContext* ctx,
                   const v1::ExportMapRequest* request)
      : service_(service), ctx_(ctx), vehicle_id_(request->vehicle_id()) {
    const Clock::time_point arrival = Clock::now();
    const int64_t max_chunk = std::max<int64_t>(
        1, service_->options_.max_message_bytes - kChunkFramingBytes);
    chunk_bytes_ =
        std::min<int64_t>(request->chunk_bytes() == 0 ? kDefaultChunkBytes
                                                      : request->chunk_bytes(),
                          max_chunk);
    absl::StatusOr<std::shared_ptr<VehicleEntry>> entry =
        service_->ResolveOrLoad(*ctx_, vehicle_id_);
    if (!entry.ok()) {
      Done(entry.status());
      return;
    }
    std::shared_ptr<VehicleEntry> e = *std::move(entry);
    SerialQueue& queue = *e->queue;
    queue.Submit([this, e = std::move(e), arrival] {
      absl::Status status = Serialize(e, arrival);
      if (!status.ok()) {
        Done(status);
        return;
      }
      WriteNext();
    });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Done(absl::CancelledError("the stream broke while sending the map"));
      return;
    }
    WriteNext();
  }
  void OnDone() override { delete this; }

 private:
  absl::Status Serialize(const std::shared_ptr<VehicleEntry>& entry,
                         Clock::time_point arrival) {
    VehicleCall call(ctx_, entry, arrival);
    BLINDSPOT_RETURN_IF_ERROR(call.CheckAlive());
    absl::StatusOr<session::VehicleSession*> session = call.Lock();
    if (!session.ok()) return session.status();
    absl::StatusOr<std::string> bytes = (*session)->mutable_map().ToBtBytes();
    if (!bytes.ok()) return bytes.status();
    data_ = *std::move(bytes);
    revision_ = (*session)->map().revision();
    return absl::OkStatus();
  }

  void WriteNext() {
    if (offset_ >= data_.size() && wrote_any_) {
      Done(absl::OkStatus());
      return;
    }
    const size_t n = std::min<size_t>(static_cast<size_t>(chunk_bytes_),
                                      data_.size() - offset_);
    chunk_.set_data(data_.substr(offset_, n));
    chunk_.set_total_bytes(data_.size());
    chunk_.set_map_revision(revision_);
    offset_ += n;
    wrote_any_ = true;
    StartWrite(&chunk_);
  }

  void Done(const absl::Status& status) {
    LogIfError("ExportMap", vehicle_id_, status);
    Finish(ToGrpcStatus(status));
  }

  PlannerService* const service_;
  grpc::CallbackServerContext* const ctx_;
  const std::string vehicle_id_;
  int64_t chunk_bytes_ = kDefaultChunkBytes;
  std::string data_;
  uint64_t revision_ = 0;
  size_t offset_ = 0;
  bool wrote_any_ = false;
  v1::MapChunk chunk_;
};

grpc::ServerWriteReactor<v1::MapChunk>* PlannerService::ExportMap(
    grpc::CallbackServerContext* ctx, const v1::ExportMapRequest* request) {
  return new ExportMapReactor(this, ctx, request);
}

class PlannerService::ImportMapReactor
    : public grpc::ServerReadReactor<v1::ImportMapRequest> {
 public:
  ImportMapReactor(PlannerService* service, grpc::CallbackServerContext* ctx,
                   v1::ImportMapResponse* response)
      : service_(service), ctx_(ctx), response_(response) {
    StartRead(&message_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {
      EndOfStream();
      return;
    }
    if (messages_ == 0) {
      vehicle_id_ = message_.vehicle_id();
      absl::StatusOr<std::shared_ptr<VehicleEntry>> entry =
          service_->ResolveOrLoad(*ctx_, vehicle_id_);
      if (!entry.ok()) {
        Done(entry.status());
        return;
      }
      entry_ = *std::move(entry);
    } else if (!message_.vehicle_id().empty() &&
               message_.vehicle_id() != vehicle_id_) {
      Done(absl::InvalidArgumentError(
          absl::StrCat("vehicle_id: message ", messages_, " names '",
                       absl::CHexEscape(message_.vehicle_id()),
                       "' but the first named '", vehicle_id_, "'")));
      return;
    }
    const int64_t limit = service_->options_.max_import_bytes;
    if (static_cast<int64_t>(data_.size() + message_.data().size()) > limit) {
      Done(absl::ResourceExhaustedError(
          absl::StrCat("data: the imported map exceeds ", limit,
                       " bytes (max_import_bytes)")));
      return;
    }
    data_.append(message_.data());
    ++messages_;
    message_.Clear();
    StartRead(&message_);
  }

  void OnDone() override { delete this; }

 private:
  void EndOfStream() {
    if (ctx_->IsCancelled()) {
      Done(absl::CancelledError("the caller cancelled the import"));
      return;
    }
    if (messages_ == 0) {
      Done(absl::InvalidArgumentError(
          "vehicle_id: the stream ended before a message named the vehicle"));
      return;
    }
    const Clock::time_point arrival = Clock::now();
    SerialQueue& queue = *entry_->queue;
    queue.Submit([this, arrival] { Done(Import(arrival)); });
  }

  absl::Status Import(Clock::time_point arrival) {
    VehicleCall call(ctx_, entry_, arrival);
    BLINDSPOT_RETURN_IF_ERROR(call.CheckAlive());
    map::OccupancyMapConfig map_config;
    {
      absl::StatusOr<session::VehicleSession*> session = call.Lock();
      if (!session.ok()) return session.status();
      map_config = (*session)->config().map;
      call.Unlock();  // parse without holding the vehicle
    }
    absl::StatusOr<map::OccupancyMap> map = ParseBt(data_, map_config);
    if (!map.ok()) return map.status();
    const uint64_t occupied = CountOccupiedLeaves(*map);
    absl::StatusOr<session::VehicleSession*> session = call.Lock();
    if (!session.ok()) return session.status();
    BLINDSPOT_RETURN_IF_ERROR((*session)->ReplaceMap(*std::move(map)));
    VehicleEntry& entry = call.entry();
    entry.mu.AssertHeld();
    ++entry.edits;
    response_->set_map_revision((*session)->map().revision());
    response_->set_bytes_received(data_.size());
    response_->set_occupied_cells(occupied);
    return absl::OkStatus();
  }

  void Done(const absl::Status& status) {
    LogIfError("ImportMap", vehicle_id_, status);
    Finish(ToGrpcStatus(status));
  }

  PlannerService* const service_;
  grpc::CallbackServerContext* const ctx_;
  v1::ImportMapResponse* const response_;
  v1::ImportMapRequest message_;
  std::string vehicle_id_;
  std::shared_ptr<VehicleEntry> entry_;
  std::string data_;
  int messages_ = 0;
};

grpc::ServerReadReactor<v1::ImportMapRequest>* PlannerService::ImportMap(
    grpc::CallbackServerContext* ctx, v1::ImportMapResponse* response) {
  return new ImportMapReactor(this, ctx, response);
}

}  // namespace blindspot::server
