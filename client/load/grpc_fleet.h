// GrpcFleet: the load generator's vehicles on a blindspot server, and the
// Transport (schedule.h) that sends their scheduled calls with gRPC's
// callback API (stub->async()->Step(...)): a call in flight is a small heap
// object, not a thread, so thousands may be in flight while one thread
// drives the schedule; completions run on gRPC's own threads.
//
// Each vehicle k is "<id_prefix>-<k>" with the configuration of its
// recorded flight (server::ToProto of sim::SessionConfigFor), and sends
// its flight's frames and states (recorded_flight.h) restamped on its
// clock, with the routing header x-blindspot-vehicle. Vehicles are spread
// over `channels` channels, each with its own connection (a local
// subchannel pool), as a fleet of separate clients would be.
//
// Setup, the stats snapshots and teardown are synchronous (the client
// library, client/client.h, with its retries of idempotent calls); they
// are not part of the measured run and are counted apart (setup_calls).
//
// Usage:
//   GrpcFleet fleet(options, &clock, flights);
//   absl::Status s = fleet.Setup(start_t_s, /*plan=*/true);
//   LoadRunner runner(run_options, &clock, &fleet);
//   RunResult r = runner.Run(plans);
//   absl::StatusOr<ServerTotals> totals = fleet.Teardown();
//
// Thread safety: Send is thread-safe; Setup, Teardown and the stats calls
// are thread-compatible (one thread). The destructor waits for the calls in
// flight (their deadline bounds the wait).
#ifndef BLINDSPOT_CLIENT_LOAD_GRPC_FLEET_H_
#define BLINDSPOT_CLIENT_LOAD_GRPC_FLEET_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "blindspot/v1/planner.grpc.pb.h"
#include "client/client.h"
#include "client/load/recorded_flight.h"
#include "client/load/schedule.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace blindspot::load {

struct FleetOptions {
  std::string target = "127.0.0.1:50051";
  int vehicles = 1;
  // Channels (connections) the vehicles are spread over, round robin; 0:
  // one per vehicle.
  int channels = 0;
  // Deadline of every call, scheduled or not.
  double deadline_s = 5.0;
  // Vehicle k is "<id_prefix>-<k>".
  std::string id_prefix = "load";
  // Whether the vehicles exist on the server (false for Check alone).
  bool create_vehicles = true;
  // How long Setup waits for the first connection.
  double connect_timeout_s = 10.0;
};

// What the server held for the fleet at the end (GetVehicle of each
// vehicle before it is deleted).
struct ServerTotals {
  int vehicles = 0;
  // Sums over the vehicles: the map revision (one per accepted map
  // update, the setup's included) and the session counters.
  uint64_t map_revisions = 0;
  int64_t plans = 0;
  int64_t replans = 0;
  int64_t switches = 0;
  int64_t emergency_stops = 0;
  int64_t goals_reached = 0;
};

class GrpcFleet : public Transport {
 public:
  // `clock` must outlive the fleet; flight_of_vehicle[k] (not owned, must
  // outlive the fleet) is vehicle k's flight.
  GrpcFleet(const FleetOptions& options, Clock* clock,
            std::vector<const RecordedFlight*> flight_of_vehicle);
  ~GrpcFleet() override;
  GrpcFleet(const GrpcFleet&) = delete;
  GrpcFleet& operator=(const GrpcFleet&) = delete;

  // Connects (UNAVAILABLE naming the target when the server cannot be
  // reached within connect_timeout_s) and, with create_vehicles, creates
  // every vehicle (ALREADY_EXISTS when one exists: a leftover of another
  // run). With `plan`, each vehicle then looks (UpdateMap of the last frame
  // at or before its start_t_s[k]) and plans from its state at start_t_s[k]
  // (PlanInitial, stamped on its clock); when that plan fails the next
  // states are tried (up to 10) and start_t_s[k] moves to the one that
  // planned. A planner error on all of them is FAILED_PRECONDITION.
  absl::Status Setup(std::vector<double>* start_t_s, bool plan);

  // Calls made by Setup and Teardown, by RPC name (never measured).
  const std::map<std::string, int64_t>& setup_calls() const {
    return setup_calls_;
  }

  // GetServerStats (UNIMPLEMENTED from a server that has no stats).
  absl::StatusOr<::blindspot::v1::ServerStats> GetServerStats();
  // An asynchronous GetServerStats whose worker queue depth and resident
  // memory are folded into the maxima below; at most one in flight.
  void PollServerStats();
  int worker_queue_depth_max() const;
  uint64_t resident_memory_bytes_max() const;
  int64_t server_stats_polls() const;

  // GetVehicle of every vehicle, then DeleteVehicle of every vehicle (all
  // are tried; the first error is returned, with the totals of the
  // vehicles that answered when none failed).
  absl::StatusOr<ServerTotals> Teardown();

  // Transport: builds the call's request from the vehicle's flight and
  // starts it with the deadline.
  void Send(const PlannedCall& call,
            std::function<void(const CallOutcome&)> done) override;

  std::string VehicleId(int vehicle) const;

 private:
  template <typename Request, typename Response, typename Start,
            typename Timing>
  void StartCall(int vehicle, bool routed, Request request, Start start,
                 Timing timing, std::function<void(const CallOutcome&)> done);
  void Finished();
  int ChannelOf(int vehicle) const;

  const FleetOptions options_;
  Clock* const clock_;
  const std::vector<const RecordedFlight*> flights_;
  std::vector<std::shared_ptr<grpc::Channel>> channels_;
  std::vector<std::unique_ptr<::blindspot::v1::PlannerService::Stub>> stubs_;
  std::vector<std::unique_ptr<grpc::health::v1::Health::Stub>> health_;
  std::vector<std::unique_ptr<Client>> clients_;
  std::map<std::string, int64_t> setup_calls_;
  std::vector<bool> created_;

  mutable absl::Mutex mu_;
  int64_t in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  bool poll_in_flight_ ABSL_GUARDED_BY(mu_) = false;
  int64_t polls_ ABSL_GUARDED_BY(mu_) = 0;
  int queue_depth_max_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t rss_max_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_GRPC_FLEET_H_
