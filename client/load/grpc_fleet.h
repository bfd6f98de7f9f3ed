// GrpcFleet: the load generator's vehicles on a blindspot server, and the
// Transport (schedule.h) that sends their scheduled calls with gRPC's
// callback API (stub->async()->Step(...)): a call in flight is a small heap
// object, not a thread, so thousands may be in flight while one thread
// drives the schedule; completions run on gRPC's own threads.
//
// Simulated vehicle k flies server vehicles "<id_prefix>-<k>" (generation
// 0) and "<id_prefix>-<k>.<g>" (generation g >= 1: the full mix's fresh
// vehicle per lap, schedule.h), each with the configuration of k's
// recorded flight (server::ToProto of sim::SessionConfigFor), and sends
// its flight's frames and states (recorded_flight.h) restamped on its
// clock, with the routing header x-blindspot-vehicle. Vehicles are spread
// over `channels` channels, each with its own connection (a local
// subchannel pool), as a fleet of separate clients would be.
//
// Setup, the stats snapshots and teardown are synchronous (setup and
// teardown through the client library, client/client.h, with its retries
// of idempotent calls); they are not part of the measured run and are
// counted apart (setup_calls).
//
// Usage:
//   GrpcFleet fleet(options, &clock, flights);
//   absl::Status s = fleet.Setup(&start_t_s, SetupMode::kReplay, laps);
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
  // Vehicles set up at once (threads), to keep a large setup short.
  int setup_threads = 4;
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
  // The map updates the fleet saw accepted (OK) by those vehicles, setup
  // and run: equal to map_revisions when the server applied exactly the
  // updates it acknowledged.
  uint64_t map_revisions_expected = 0;
  int64_t plans = 0;
  int64_t replans = 0;
  int64_t switches = 0;
  int64_t emergency_stops = 0;
  int64_t goals_reached = 0;
};

// What Setup does for each vehicle.
enum class SetupMode {
  kConnectOnly,  // no vehicles (Check alone)
  kCreate,       // create only (UpdateMap / GetVehicle alone)
  // Create, look (UpdateMap of the last frame at or before the start) and
  // plan from the state at the start (the state RPCs alone).
  kCreateAndPlan,
  // The full mix: create, then replay the recorded flight up to the start
  // (frame 0 and PlanInitial from state 0, then every event of the lap up
  // to start_t_s in order), so that the server vehicle is exactly where
  // the in-process flight was; also create generation 1 when the start is
  // past the lap's CreateVehicle.
  kReplay,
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
  // reached within connect_timeout_s) and sets the vehicles up (`mode`;
  // laps[k] is vehicle k's LapPlan, for kReplay). Creating a vehicle that
  // exists is ALREADY_EXISTS (a leftover of another run). kCreateAndPlan:
  // when the plan at start_t_s[k] fails the next states are tried (up to
  // 10) and start_t_s[k] moves to the one that planned; a planner error on
  // all of them is FAILED_PRECONDITION. kReplay: a call of the replay that
  // fails is FAILED_PRECONDITION naming it.
  absl::Status Setup(std::vector<double>* start_t_s, SetupMode mode,
                     const std::vector<const LapPlan*>& laps);

  // Calls made by Setup and Teardown, by RPC name (never measured).
  std::map<std::string, int64_t> setup_calls() const;

  // GetServerStats (UNIMPLEMENTED from a server that has no stats).
  absl::StatusOr<::blindspot::v1::ServerStats> GetServerStats();
  // An asynchronous GetServerStats whose worker queue depth and resident
  // memory are folded into the maxima below; at most one in flight.
  void PollServerStats();
  int worker_queue_depth_max() const;
  uint64_t resident_memory_bytes_max() const;
  int64_t server_stats_polls() const;

  // GetVehicle, then DeleteVehicle, of every server vehicle the fleet may
  // have created and not deleted (all are tried; NOT_FOUND is no error:
  // a CreateVehicle that failed may not have created it). The first other
  // error is returned; else the totals of the vehicles that answered.
  absl::StatusOr<ServerTotals> Teardown();

  // Transport: builds the call's request from the vehicle's flight and
  // starts it with the deadline.
  void Send(const PlannedCall& call,
            std::function<void(const CallOutcome&)> done) override;

  // "<id_prefix>-<vehicle>", with ".<generation>" from generation 1 on.
  std::string VehicleId(int vehicle, int64_t generation = 0) const;

 private:
  template <typename Request, typename Response, typename Start,
            typename Timing>
  // Starts the call with the deadline and, unless routing_id is empty, the
  // routing header.
  void StartCall(const std::string& routing_id, Request request, Start start,
                 Timing timing, std::function<void(const CallOutcome&)> done);
  void Finished();
  int ChannelOf(int vehicle) const;
  // Setup of vehicle k (any thread).
  absl::Status SetupVehicle(int k, double* start_t_s, SetupMode mode,
                            const LapPlan* lap);
  absl::Status CreateOne(int k, int64_t generation);
  // Send, waiting for the outcome.
  CallOutcome SendAndWait(const PlannedCall& call);
  void CountSetup(const std::string& rpc, int64_t n = 1);

  const FleetOptions options_;
  Clock* const clock_;
  const std::vector<const RecordedFlight*> flights_;
  std::vector<std::shared_ptr<grpc::Channel>> channels_;
  std::vector<std::unique_ptr<::blindspot::v1::PlannerService::Stub>> stubs_;
  std::vector<std::unique_ptr<grpc::health::v1::Health::Stub>> health_;
  std::vector<std::unique_ptr<Client>> clients_;
  mutable absl::Mutex mu_;
  std::map<std::string, int64_t> setup_calls_ ABSL_GUARDED_BY(mu_);
  // Server vehicles (vehicle, generation) that may exist, and the map
  // updates each acknowledged.
  std::map<std::pair<int, int64_t>, uint64_t> live_ ABSL_GUARDED_BY(mu_);
  int64_t in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  bool poll_in_flight_ ABSL_GUARDED_BY(mu_) = false;
  int64_t polls_ ABSL_GUARDED_BY(mu_) = 0;
  int queue_depth_max_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t rss_max_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_GRPC_FLEET_H_
