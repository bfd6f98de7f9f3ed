// PlannerServer: the blindspot gRPC planning service in a process: the
// PlannerService (planner_service.h) on the callback API, a worker pool for
// the planning work, the vehicle registry, grpc.health.v1 and server
// reflection, (with data_dir) persistence of every vehicle, and metrics:
// every RPC is counted and timed by an interceptor (metrics.h) that also
// adds x-blindspot-replica: <replica_id> to every response's initial
// metadata; GetServerStats answers the figures, and with metrics_listen
// they are served as Prometheus text over HTTP (metrics_http.h). With
// tls_cert_file and tls_key_file the gRPC port speaks TLS only (with
// tls_client_ca_file: mutual TLS).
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
  // config, map (.ot) and active trajectory are written there atomically
  // every save_interval_s and at shutdown, and loaded on the vehicle's
  // first call (see vehicle_idle_release_s).
  std::string data_dir;
  double save_interval_s = 30.0;
  // With data_dir: every accepted map update (UpdateMap, Step with sensor
  // data) is appended to the vehicle's update log before the reply
  // (persistence.h); each save compacts the log into a new snapshot.
  // "every_call": fdatasync before each reply (an acknowledged update
  // survives a crash of the process or of the machine). "batched": write()
  // before the reply (survives a crash of the process, kill -9 included),
  // fdatasync every durability_batch_ms (a power or kernel failure may lose
  // up to that many ms of acknowledged updates).
  std::string durability = "every_call";
  int durability_batch_ms = 20;
  // With data_dir, which replicas may share (any filesystem with flock; in
  // Kubernetes a ReadWriteMany volume): a vehicle is held by one server at
  // a time, under <data_dir>/vehicles/<id>/LEASE (persistence.h). Vehicles
  // load on their first call (none at start), from whichever replica saved
  // them; a call for a vehicle another live replica holds is UNAVAILABLE
  // naming it. A vehicle without calls for this long is saved, its lease
  // released and dropped from memory (0: never); ListVehicles lists the
  // vehicles this server holds.
  double vehicle_idle_release_s = 30.0;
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
  // Sent as x-blindspot-replica on every response and reported by
  // GetServerStats: printable ASCII, at most 256 characters. Empty means
  // "<hostname>:<port>" with the bound port.
  std::string replica_id;
  // host:port for the Prometheus text over HTTP (GET /metrics, GET
  // /healthz); port 0 picks a free one (see metrics_port()). Empty: off.
  std::string metrics_listen;
  // TLS for the gRPC port (the metrics HTTP endpoint stays plain HTTP):
  // PEM files of the server's certificate chain and of its private key,
  // both or neither. Neither: plaintext gRPC. BuildAndStart reads them
  // (NOT_FOUND naming the option and file when one does not exist,
  // INVALID_ARGUMENT when it cannot be read or holds no PEM certificate /
  // private key); a key that does not match the certificate fails the bind
  // (UNAVAILABLE).
  std::string tls_cert_file;
  std::string tls_key_file;
  // PEM CA certificates; set (only with tls_cert_file): mutual TLS, every
  // client must present a certificate signed by one of them, or its TLS
  // handshake fails (the client's calls end UNAVAILABLE).
  std::string tls_client_ca_file;
};

// InvalidArgument naming the offending option (rules between fields too).
absl::Status ValidateServerOptions(const ServerOptions& options);

class PlannerServer {
 public:
  // Validates options, opens data_dir (vehicles load on their first call),
  // starts listening.
  static absl::StatusOr<std::unique_ptr<PlannerServer>> BuildAndStart(
      const ServerOptions& options);
  ~PlannerServer();  // Shutdown(absl::ZeroDuration()) if still running

  int port() const;             // the bound port
  std::string address() const;  // "127.0.0.1:<port>"
  int num_vehicles() const;
  // The bound port of metrics_listen; 0 when it is off.
  int metrics_port() const;
  // The id sent in x-blindspot-replica (options.replica_id or the default).
  std::string replica_id() const;

  // Stops the metrics HTTP server, stops accepting calls, lets in-flight
  // calls finish until `drain` passes (then cancels them), stops the
  // workers, saves every vehicle (with data_dir). Returns the save status.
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
