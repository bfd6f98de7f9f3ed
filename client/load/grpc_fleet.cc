#include "client/load/grpc_fleet.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"

namespace blindspot::load {
namespace {

namespace api = ::blindspot::v1;

// The routing header of planner.proto.
constexpr char kRoutingHeader[] = "x-blindspot-vehicle";
// Setup: states tried after a failed initial plan.
constexpr int kPlanAttempts = 10;
constexpr int kMaxMessageBytes = 64 << 20;

using Done = std::function<void(const CallOutcome&)>;
using Callback = std::function<void(grpc::Status)>;

void FillTiming(const api::ComputeTiming& timing, CallOutcome* out) {
  out->has_timing = true;
  out->queue_ms = timing.queue_ms();
  out->compute_ms = timing.compute_ms();
  out->stages_ms.reserve(timing.stages_size());
  for (const api::StageTime& stage : timing.stages()) {
    out->stages_ms.emplace_back(stage.stage(), stage.compute_ms());
  }
}

// Timing extractors of the responses that carry one.
template <typename Response>
void TimingOf(const Response& response, CallOutcome* out) {
  if (response.has_timing()) FillTiming(response.timing(), out);
}
void NoTiming(const google::protobuf::Message&, CallOutcome*) {}

std::chrono::system_clock::time_point DeadlineIn(double seconds) {
  return std::chrono::system_clock::now() +
         std::chrono::duration_cast<std::chrono::system_clock::duration>(
             std::chrono::duration<double>(seconds));
}

}  // namespace

GrpcFleet::GrpcFleet(const FleetOptions& options, Clock* clock,
                     std::vector<const RecordedFlight*> flight_of_vehicle)
    : options_(options), clock_(clock), flights_(std::move(flight_of_vehicle)) {
  const int vehicles = std::max(options_.vehicles, 1);
  const int n =
      options_.channels > 0 ? std::min(options_.channels, vehicles) : vehicles;
  ClientOptions client_options;
  client_options.target = options_.target;
  client_options.default_deadline = absl::Seconds(options_.deadline_s);
  client_options.max_message_bytes = kMaxMessageBytes;
  for (int i = 0; i < n; ++i) {
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(kMaxMessageBytes);
    args.SetMaxSendMessageSize(kMaxMessageBytes);
    // Its own connection, as a separate client would have.
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    std::shared_ptr<grpc::Channel> channel = grpc::CreateCustomChannel(
        options_.target, grpc::InsecureChannelCredentials(), args);
    stubs_.push_back(api::PlannerService::NewStub(channel));
    health_.push_back(grpc::health::v1::Health::NewStub(channel));
    clients_.push_back(std::make_unique<Client>(channel, client_options));
    channels_.push_back(std::move(channel));
  }
}

GrpcFleet::~GrpcFleet() {
  absl::MutexLock lock(&mu_);
  mu_.Await(absl::Condition(
      +[](GrpcFleet* f) ABSL_EXCLUSIVE_LOCKS_REQUIRED(f->mu_) {
        return f->in_flight_ == 0 && !f->poll_in_flight_;
      },
      this));
}

std::string GrpcFleet::VehicleId(int vehicle, int64_t generation) const {
  if (generation == 0) return absl::StrCat(options_.id_prefix, "-", vehicle);
  return absl::StrCat(options_.id_prefix, "-", vehicle, ".", generation);
}

int GrpcFleet::ChannelOf(int vehicle) const {
  return vehicle % static_cast<int>(channels_.size());
}

void GrpcFleet::CountSetup(const std::string& rpc, int64_t n) {
  absl::MutexLock lock(&mu_);
  setup_calls_[rpc] += n;
}

std::map<std::string, int64_t> GrpcFleet::setup_calls() const {
  absl::MutexLock lock(&mu_);
  return setup_calls_;
}

absl::Status GrpcFleet::CreateOne(int k, int64_t generation) {
  api::CreateVehicleRequest create;
  create.set_vehicle_id(VehicleId(k, generation));
  *create.mutable_config() = flights_[k]->config;
  CountSetup("CreateVehicle");
  {
    absl::MutexLock lock(&mu_);
    live_.emplace(std::make_pair(k, generation), 0);
  }
  absl::StatusOr<api::CreateVehicleResponse> created =
      clients_[ChannelOf(k)]->CreateVehicle(create);
  if (!created.ok()) {
    return absl::Status(created.status().code(),
                        absl::StrCat("CreateVehicle ", create.vehicle_id(),
                                     ": ", created.status().message()));
  }
  if (!created->created()) {
    absl::MutexLock lock(&mu_);
    live_.erase(std::make_pair(k, generation));  // not ours to delete
    return absl::AlreadyExistsError(
        absl::StrCat("vehicle ", create.vehicle_id(),
                     " exists already on the server (another run?)"));
  }
  return absl::OkStatus();
}

CallOutcome GrpcFleet::SendAndWait(const PlannedCall& call) {
  absl::Notification done;
  CallOutcome out;
  Send(call, [&](const CallOutcome& outcome) {
    out = outcome;
    done.Notify();
  });
  done.WaitForNotification();
  return out;
}

absl::Status GrpcFleet::SetupVehicle(int k, double* start_t_s, SetupMode mode,
                                     const LapPlan* lap) {
  if (absl::Status s = CreateOne(k, 0); !s.ok()) return s;
  const RecordedFlight& flight = *flights_[k];
  const double start = *start_t_s;
  if (mode == SetupMode::kReplay) {
    if (lap != nullptr && lap->create_t_s && start >= *lap->create_t_s - 1e-9) {
      if (absl::Status s = CreateOne(k, 1); !s.ok()) return s;
    }
    // The flight from its start: frame 0, the initial plan, then every
    // event of lap 0 up to the vehicle's start, in order.
    std::vector<PlannedCall> calls;
    PlannedCall first;
    first.vehicle = k;
    first.rpc = Rpc::kUpdateMap;
    calls.push_back(first);
    first.rpc = Rpc::kPlanInitial;
    calls.push_back(first);
    if (lap != nullptr) {
      for (const LapEvent& e : lap->events) {
        if (e.lap_start || e.rpc == Rpc::kCreateVehicle) continue;
        if (e.t_s > start + 1e-9) break;
        PlannedCall c;
        c.vehicle = k;
        c.rpc = e.rpc;
        c.index = e.index;
        c.stamp_s = e.t_s;
        calls.push_back(c);
      }
    }
    for (const PlannedCall& c : calls) {
      CountSetup(RpcName(c.rpc));
      const CallOutcome outcome = SendAndWait(c);
      if (outcome.code != absl::StatusCode::kOk) {
        return absl::FailedPreconditionError(absl::StrCat(
            "replaying the flight of ", VehicleId(k), " up to t = ", start,
            " s: ", RpcName(c.rpc), " at ", c.stamp_s, " s ended ",
            absl::StatusCodeToString(outcome.code)));
      }
    }
    return absl::OkStatus();
  }
  if (mode != SetupMode::kCreateAndPlan) return absl::OkStatus();

  // The first state at or after the vehicle's start, and the last frame
  // before it.
  size_t j = 0;
  while (j + 1 < flight.states.size() && flight.states[j].t_s < start - 1e-9) {
    ++j;
  }
  size_t f = 0;
  while (f + 1 < flight.frames.size() &&
         flight.frames[f + 1].t_s <= flight.states[j].t_s + 1e-9) {
    ++f;
  }
  PlannedCall look;
  look.vehicle = k;
  look.rpc = Rpc::kUpdateMap;
  look.index = static_cast<int>(f);
  look.stamp_s = flight.frames[f].t_s;
  CountSetup("UpdateMap");
  const CallOutcome looked = SendAndWait(look);
  if (looked.code != absl::StatusCode::kOk) {
    return absl::Status(looked.code,
                        absl::StrCat("UpdateMap of ", VehicleId(k), " failed"));
  }
  Client& client = *clients_[ChannelOf(k)];
  absl::Status planned = absl::UnknownError("not tried");
  for (int attempt = 0; attempt < kPlanAttempts && j < flight.states.size();
       ++attempt, ++j) {
    api::PlanInitialRequest request;
    request.set_vehicle_id(VehicleId(k));
    *request.mutable_state() = flight.states[j].state;
    request.mutable_state()->set_stamp_s(flight.states[j].t_s);
    *request.mutable_goal_m() = flight.goal_m;
    CountSetup("PlanInitial");
    planned = client.PlanInitial(request).status();
    if (planned.ok()) {
      *start_t_s = flight.states[j].t_s;
      break;
    }
    const absl::StatusCode code = planned.code();
    if (code == absl::StatusCode::kUnavailable ||
        code == absl::StatusCode::kDeadlineExceeded ||
        code == absl::StatusCode::kNotFound) {
      break;  // not the planner's verdict
    }
  }
  if (!planned.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("PlanInitial of ", VehicleId(k), " near t = ", start,
                     " s of its flight: ", planned.ToString()));
  }
  return absl::OkStatus();
}

absl::Status GrpcFleet::Setup(std::vector<double>* start_t_s, SetupMode mode,
                              const std::vector<const LapPlan*>& laps) {
  const auto deadline = DeadlineIn(options_.connect_timeout_s);
  for (const std::shared_ptr<grpc::Channel>& channel : channels_) {
    if (!channel->WaitForConnected(deadline)) {
      return absl::UnavailableError(
          absl::StrCat("cannot connect to ", options_.target, " within ",
                       options_.connect_timeout_s, " s"));
    }
  }
  if (mode == SetupMode::kConnectOnly || !options_.create_vehicles) {
    return absl::OkStatus();
  }
  // Vehicles in parallel, each in order; the first error wins.
  std::atomic<int> next{0};
  absl::Mutex error_mu;
  absl::Status first_error;
  auto work = [&] {
    for (int k = next++; k < options_.vehicles; k = next++) {
      {
        absl::MutexLock lock(&error_mu);
        if (!first_error.ok()) return;
      }
      const LapPlan* lap =
          k < static_cast<int>(laps.size()) ? laps[k] : nullptr;
      absl::Status s = SetupVehicle(k, &(*start_t_s)[k], mode, lap);
      if (!s.ok()) {
        absl::MutexLock lock(&error_mu);
        if (first_error.ok()) first_error = s;
        return;
      }
    }
  };
  const int threads =
      std::max(1, std::min(options_.setup_threads, options_.vehicles));
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back(work);
  for (std::thread& t : pool) t.join();
  return first_error;
}

absl::StatusOr<api::ServerStats> GrpcFleet::GetServerStats() {
  grpc::ClientContext ctx;
  ctx.set_deadline(DeadlineIn(options_.deadline_s));
  api::GetServerStatsRequest request;
  api::ServerStats response;
  CountSetup("GetServerStats");
  const grpc::Status s = stubs_[0]->GetServerStats(&ctx, request, &response);
  if (!s.ok()) {
    return absl::Status(static_cast<absl::StatusCode>(s.error_code()),
                        absl::StrCat("GetServerStats: ", s.error_message()));
  }
  return response;
}

void GrpcFleet::PollServerStats() {
  struct Poll {
    grpc::ClientContext ctx;
    api::GetServerStatsRequest request;
    api::ServerStats response;
  };
  {
    absl::MutexLock lock(&mu_);
    if (poll_in_flight_) return;
    poll_in_flight_ = true;
  }
  auto* poll = new Poll;
  poll->ctx.set_deadline(DeadlineIn(options_.deadline_s));
  stubs_[0]->async()->GetServerStats(
      &poll->ctx, &poll->request, &poll->response,
      [this, poll](grpc::Status s) {
        absl::MutexLock lock(&mu_);
        if (s.ok()) {
          ++polls_;
          queue_depth_max_ =
              std::max(queue_depth_max_, poll->response.worker_queue_depth());
          rss_max_ = std::max<uint64_t>(rss_max_,
                                        poll->response.resident_memory_bytes());
        }
        delete poll;
        poll_in_flight_ = false;
      });
}

int GrpcFleet::worker_queue_depth_max() const {
  absl::MutexLock lock(&mu_);
  return queue_depth_max_;
}

uint64_t GrpcFleet::resident_memory_bytes_max() const {
  absl::MutexLock lock(&mu_);
  return rss_max_;
}

int64_t GrpcFleet::server_stats_polls() const {
  absl::MutexLock lock(&mu_);
  return polls_;
}

absl::StatusOr<ServerTotals> GrpcFleet::Teardown() {
  std::map<std::pair<int, int64_t>, uint64_t> live;
  {
    absl::MutexLock lock(&mu_);
    live = live_;
  }
  ServerTotals totals;
  absl::Status first;
  for (const auto& [key, map_updates] : live) {
    const auto [k, generation] = key;
    const std::string id = VehicleId(k, generation);
    Client& client = *clients_[ChannelOf(k)];
    api::GetVehicleRequest get;
    get.set_vehicle_id(id);
    CountSetup("GetVehicle");
    absl::StatusOr<api::Vehicle> vehicle = client.GetVehicle(get);
    if (vehicle.ok()) {
      const api::VehicleStatus& s = vehicle->status();
      ++totals.vehicles;
      totals.map_revisions += s.map_revision();
      totals.map_revisions_expected += map_updates;
      totals.plans += s.counters().plans();
      totals.replans += s.counters().replans();
      totals.switches += s.counters().switches();
      totals.emergency_stops += s.counters().emergency_stops();
      totals.goals_reached += s.goal_reached() ? 1 : 0;
    } else if (vehicle.status().code() != absl::StatusCode::kNotFound &&
               first.ok()) {
      first = vehicle.status();
    }
    CountSetup("DeleteVehicle");
    absl::Status deleted = client.DeleteVehicle(id);
    if (deleted.ok() || deleted.code() == absl::StatusCode::kNotFound) {
      absl::MutexLock lock(&mu_);
      live_.erase(key);
    } else if (first.ok()) {
      first = absl::Status(
          deleted.code(),
          absl::StrCat("DeleteVehicle ", id, ": ", deleted.message()));
    }
  }
  if (!first.ok()) return first;
  return totals;
}

void GrpcFleet::Finished() {
  absl::MutexLock lock(&mu_);
  --in_flight_;
}

template <typename Request, typename Response, typename Start, typename Timing>
void GrpcFleet::StartCall(const std::string& routing_id, Request request,
                          Start start, Timing timing, Done done) {
  struct Call {
    grpc::ClientContext ctx;
    Request request;
    Response response;
  };
  auto* call = new Call;
  call->request = std::move(request);
  call->ctx.set_deadline(DeadlineIn(options_.deadline_s));
  if (!routing_id.empty()) call->ctx.AddMetadata(kRoutingHeader, routing_id);
  {
    absl::MutexLock lock(&mu_);
    ++in_flight_;
  }
  start(&call->ctx, &call->request, &call->response,
        [this, call, timing, done = std::move(done)](grpc::Status s) {
          CallOutcome outcome;
          outcome.completed_s = clock_->NowS();
          outcome.code = static_cast<absl::StatusCode>(s.error_code());
          if (s.ok()) timing(call->response, &outcome);
          delete call;
          done(outcome);
          Finished();
        });
}

void GrpcFleet::Send(const PlannedCall& call, Done done) {
  api::PlannerService::Stub* stub = stubs_[ChannelOf(call.vehicle)].get();
  const RecordedFlight* flight = flights_[call.vehicle];
  const std::string id = VehicleId(call.vehicle, call.generation);
  const auto key = std::make_pair(call.vehicle, call.generation);
  auto state = [&]() {
    api::VehicleState s = flight->states[call.index].state;
    s.set_stamp_s(call.stamp_s);
    return s;
  };
  switch (call.rpc) {
    case Rpc::kUpdateMap: {
      api::UpdateMapRequest r;
      r.set_vehicle_id(id);
      r.set_stamp_s(call.stamp_s);
      *r.mutable_depth_image() = flight->frames[call.index].image;
      // Count the accepted updates of each server vehicle.
      done = [this, key, done = std::move(done)](const CallOutcome& o) {
        if (o.code == absl::StatusCode::kOk) {
          absl::MutexLock lock(&mu_);
          auto it = live_.find(key);
          if (it != live_.end()) ++it->second;
        }
        done(o);
      };
      StartCall<api::UpdateMapRequest, api::UpdateMapResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::UpdateMapRequest* q,
                 api::UpdateMapResponse* a,
                 Callback cb) { stub->async()->UpdateMap(c, q, a, cb); },
          TimingOf<api::UpdateMapResponse>, std::move(done));
      return;
    }
    case Rpc::kPlanInitial: {
      api::PlanInitialRequest r;
      r.set_vehicle_id(id);
      *r.mutable_state() = state();
      *r.mutable_goal_m() = flight->goal_m;
      StartCall<api::PlanInitialRequest, api::PlanInitialResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::PlanInitialRequest* q,
                 api::PlanInitialResponse* a,
                 Callback cb) { stub->async()->PlanInitial(c, q, a, cb); },
          TimingOf<api::PlanInitialResponse>, std::move(done));
      return;
    }
    case Rpc::kClassifyOcclusion: {
      api::ClassifyOcclusionRequest r;
      r.set_vehicle_id(id);
      *r.mutable_state() = state();
      StartCall<api::ClassifyOcclusionRequest, api::ClassifyOcclusionResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::ClassifyOcclusionRequest* q,
                 api::ClassifyOcclusionResponse* a, Callback cb) {
            stub->async()->ClassifyOcclusion(c, q, a, cb);
          },
          TimingOf<api::ClassifyOcclusionResponse>, std::move(done));
      return;
    }
    case Rpc::kGetBestCandidate: {
      api::GetBestCandidateRequest r;
      r.set_vehicle_id(id);
      *r.mutable_state() = state();
      StartCall<api::GetBestCandidateRequest, api::GetBestCandidateResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::GetBestCandidateRequest* q,
                 api::GetBestCandidateResponse* a,
                 Callback cb) { stub->async()->GetBestCandidate(c, q, a, cb); },
          TimingOf<api::GetBestCandidateResponse>, std::move(done));
      return;
    }
    case Rpc::kStep: {
      api::StepRequest r;
      r.set_vehicle_id(id);
      *r.mutable_state() = state();
      StartCall<api::StepRequest, api::StepResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::StepRequest* q,
                 api::StepResponse* a,
                 Callback cb) { stub->async()->Step(c, q, a, cb); },
          TimingOf<api::StepResponse>, std::move(done));
      return;
    }
    case Rpc::kGetVehicle: {
      api::GetVehicleRequest r;
      r.set_vehicle_id(id);
      StartCall<api::GetVehicleRequest, api::Vehicle>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::GetVehicleRequest* q,
                 api::Vehicle* a,
                 Callback cb) { stub->async()->GetVehicle(c, q, a, cb); },
          NoTiming, std::move(done));
      return;
    }
    case Rpc::kCreateVehicle: {
      api::CreateVehicleRequest r;
      r.set_vehicle_id(id);
      *r.mutable_config() = flight->config;
      {
        absl::MutexLock lock(&mu_);
        live_.emplace(key, 0);
      }
      StartCall<api::CreateVehicleRequest, api::CreateVehicleResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::CreateVehicleRequest* q,
                 api::CreateVehicleResponse* a,
                 Callback cb) { stub->async()->CreateVehicle(c, q, a, cb); },
          NoTiming, std::move(done));
      return;
    }
    case Rpc::kDeleteVehicle: {
      api::DeleteVehicleRequest r;
      r.set_vehicle_id(id);
      done = [this, key, done = std::move(done)](const CallOutcome& o) {
        if (o.code == absl::StatusCode::kOk) {
          absl::MutexLock lock(&mu_);
          live_.erase(key);
        }
        done(o);
      };
      StartCall<api::DeleteVehicleRequest, api::DeleteVehicleResponse>(
          id, std::move(r),
          [stub](grpc::ClientContext* c, const api::DeleteVehicleRequest* q,
                 api::DeleteVehicleResponse* a,
                 Callback cb) { stub->async()->DeleteVehicle(c, q, a, cb); },
          NoTiming, std::move(done));
      return;
    }
    case Rpc::kCheck: {
      grpc::health::v1::Health::Stub* health =
          health_[ChannelOf(call.vehicle)].get();
      grpc::health::v1::HealthCheckRequest r;
      StartCall<grpc::health::v1::HealthCheckRequest,
                grpc::health::v1::HealthCheckResponse>(
          std::string(), std::move(r),
          [health](grpc::ClientContext* c,
                   const grpc::health::v1::HealthCheckRequest* q,
                   grpc::health::v1::HealthCheckResponse* a,
                   Callback cb) { health->async()->Check(c, q, a, cb); },
          NoTiming, std::move(done));
      return;
    }
  }
  CallOutcome outcome;
  outcome.code = absl::StatusCode::kInternal;
  outcome.completed_s = clock_->NowS();
  done(outcome);
}

}  // namespace blindspot::load
