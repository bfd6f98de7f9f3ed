// PlannerServer: the blindspot gRPC planning service in a process: the
// PlannerService (planner_service.h) on the callback API, a worker pool for
// the planning work, the vehicle registry, grpc.health.v1 and server
// reflection, and (with data_dir) persistence of every vehicle.
//
// main.cc binds flags to ServerOptions and calls BuildAndStart; tests start
// one in-process on 127.0.0.1:0 and read port().
//
// Usage:
//   ServerOptions options;
//   options.listen_address = "127.0.0.1:0";
//   absl::StatusOr<std::unique_ptr<PlannerServer>> server =
//       PlannerServer::BuildAndStart(options);
//   ... connect to (*server)->address() ...
//   (*server)->Shutdown(absl::Seconds(5));  // drain, then save
//
// Thread safety: Shutdown() and Wait() may be called from any thread, once.
#ifndef BLINDSPOT_SERVER_SERVER_H_
#define BLINDSPOT_SERVER_SERVER_H_

#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "core/session/vehicle_session.h"

namespace blindspot::server {

class WorkerPool;

struct ServerOptions {
  // host:port to listen on; port 0 picks a free one (see port()).
  std::string listen_address = "127.0.0.1:50051";
  // Planning worker threads; 0 means std::thread::hardware_concurrency().
  int workers = 0;
  // CreateVehicle beyond this many live vehicles is RESOURCE_EXHAUSTED.
  int max_vehicles = 1000;
  // Largest request or response message, bytes (gRPC's default is 4 MiB).
  int64_t max_message_bytes = 16 << 20;
  // Points of one cloud or pixels of one depth image above this are
  // OUT_OF_RANGE.
  int64_t max_points_per_frame = 2'000'000;
  // Persistence: empty keeps everything in memory. Otherwise each vehicle's
  // config, map (.bt) and active trajectory are written there atomically
  // every save_interval_s and at shutdown, and restored at start.
  std::string data_dir;
  double save_interval_s = 30.0;
  // Default vehicle parameters: a blindspot.v1.VehicleConfig in protobuf
  // JSON; its set fields override the paper's defaults for every vehicle.
  std::string vehicle_defaults_file;
  // The defaults before the file is applied (the paper's).
  session::SessionConfig base_vehicle_defaults;
  // Vehicle calls without the routing header x-blindspot-vehicle are
  // FAILED_PRECONDITION (behind a load balancer that hashes on it).
  bool require_routing_header = false;
  // ImportMap: the largest map accepted, bytes (RESOURCE_EXHAUSTED beyond);
  // 0 means 64 * max_message_bytes.
  int64_t max_import_bytes = 0;
};

// InvalidArgument naming the offending option (rules between fields too).
absl::Status ValidateServerOptions(const ServerOptions& options);

class PlannerServer {
 public:
  // Validates options, restores vehicles from data_dir, starts listening.
  static absl::StatusOr<std::unique_ptr<PlannerServer>> BuildAndStart(
      const ServerOptions& options);
  ~PlannerServer();  // Shutdown(absl::ZeroDuration()) if still running

  int port() const;             // the bound port
  std::string address() const;  // "127.0.0.1:<port>"
  int num_vehicles() const;

  // Stops accepting calls, lets in-flight calls finish until `drain`
  // passes (then cancels them), stops the workers, saves every vehicle
  // (with data_dir). Returns the save status.
  absl::Status Shutdown(absl::Duration drain);
  // Blocks until Shutdown() has completed.
  void Wait();

  // The planning workers, for tests that need them busy (e.g. to let a
  // deadline pass while a call is queued). Valid until Shutdown().
  WorkerPool& worker_pool_for_testing();

 private:
  struct Impl;
  explicit PlannerServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_SERVER_H_
