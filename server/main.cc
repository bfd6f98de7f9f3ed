// blindspot-server: the planning service as a process. Binds flags to
// ServerOptions (server.h), starts the server, prints
//   blindspot-server metrics on http://HOST:PORT/metrics  (--metrics_listen)
//   blindspot-server replica ID
//   blindspot-server listening on HOST:PORT
// on stdout when it accepts calls, and on SIGTERM or SIGINT drains for up to
// 10 s, saves every vehicle (with --data_dir) and exits 0.
//
// Usage:
//   blindspot-server --listen=0.0.0.0:50051 --data_dir=/var/lib/blindspot
//   blindspot-server --tls_cert=server.pem --tls_key=server.key  # TLS
//       [--tls_client_ca=client-ca.pem]                          # mutual TLS
//
// Signals are blocked in every thread and taken by sigwait() in main, so no
// gRPC call runs in a signal handler.
#include <pthread.h>
#include <signal.h>

#include <cstdint>
#include <cstdio>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/server.h"

namespace {
const blindspot::server::ServerOptions kDefaults;
}  // namespace

ABSL_FLAG(std::string, listen, kDefaults.listen_address,
          "host:port to listen on; port 0 picks a free one");
ABSL_FLAG(int, workers, kDefaults.workers,
          "planning worker threads; 0: one per hardware thread");
ABSL_FLAG(int, max_vehicles, kDefaults.max_vehicles,
          "CreateVehicle beyond this many vehicles is RESOURCE_EXHAUSTED");
ABSL_FLAG(int64_t, max_message_bytes, kDefaults.max_message_bytes,
          "largest request or response message, bytes");
ABSL_FLAG(int64_t, max_points_per_frame, kDefaults.max_points_per_frame,
          "points of a cloud / pixels of a depth image above this are "
          "OUT_OF_RANGE");
ABSL_FLAG(std::string, data_dir, kDefaults.data_dir,
          "directory to persist vehicles in (empty: memory only)");
ABSL_FLAG(double, save_interval_s, kDefaults.save_interval_s,
          "with --data_dir: seconds between saves of changed vehicles");
ABSL_FLAG(std::string, durability, kDefaults.durability,
          "with --data_dir: when an acknowledged map update is on disk: "
          "every_call (fdatasync before each reply) or batched (write() "
          "before the reply, fdatasync every --durability_batch_ms; a power "
          "failure may lose that much); see docs/DEPLOY.md");
ABSL_FLAG(int, durability_batch_ms, kDefaults.durability_batch_ms,
          "with --durability=batched: ms between fdatasyncs of the logs");
ABSL_FLAG(double, vehicle_idle_release_s, kDefaults.vehicle_idle_release_s,
          "with --data_dir: a vehicle without calls this long is saved, its "
          "lease released and dropped from memory (0: never)");
ABSL_FLAG(std::string, vehicle_defaults, kDefaults.vehicle_defaults_file,
          "a blindspot.v1.VehicleConfig in protobuf JSON whose set fields "
          "override the paper's defaults for every vehicle");
ABSL_FLAG(bool, require_routing_header, kDefaults.require_routing_header,
          "reject vehicle calls without the x-blindspot-vehicle header");
ABSL_FLAG(std::string, replica_id, kDefaults.replica_id,
          "sent as x-blindspot-replica on every response and reported by "
          "GetServerStats (empty: <hostname>:<port>)");
ABSL_FLAG(std::string, metrics_listen, kDefaults.metrics_listen,
          "host:port for Prometheus text over HTTP (GET /metrics, GET "
          "/healthz); port 0 picks one; empty: off");
ABSL_FLAG(std::string, tls_cert, kDefaults.tls_cert_file,
          "PEM certificate chain of the server: the gRPC port speaks TLS "
          "(with --tls_key; empty: plaintext)");
ABSL_FLAG(std::string, tls_key, kDefaults.tls_key_file,
          "PEM private key of --tls_cert (unencrypted)");
ABSL_FLAG(std::string, tls_client_ca, kDefaults.tls_client_ca_file,
          "PEM CA certificates: mutual TLS, clients must present a "
          "certificate signed by one of them (needs --tls_cert)");

namespace {
constexpr absl::Duration kDrain = absl::Seconds(10);
}  // namespace

int main(int argc, char** argv) {
  // Debian builds abseil without NDEBUG, so absl::Mutex keeps its
  // lock-order graph for deadlock detection: every lock and every Mutex
  // destruction (gRPC creates and destroys Mutexes per call) takes a global
  // graph lock. A debugging aid the tests keep; off in the binary.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  // Before any thread exists, so that every thread inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  absl::SetProgramUsageMessage(
      "blindspot-server: the occlusion-aware planning service (gRPC "
      "blindspot.v1.PlannerService)");
  absl::ParseCommandLine(argc, argv);

  blindspot::server::ServerOptions options;
  options.listen_address = absl::GetFlag(FLAGS_listen);
  options.workers = absl::GetFlag(FLAGS_workers);
  options.max_vehicles = absl::GetFlag(FLAGS_max_vehicles);
  options.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  options.max_points_per_frame = absl::GetFlag(FLAGS_max_points_per_frame);
  options.data_dir = absl::GetFlag(FLAGS_data_dir);
  options.save_interval_s = absl::GetFlag(FLAGS_save_interval_s);
  options.durability = absl::GetFlag(FLAGS_durability);
  options.durability_batch_ms = absl::GetFlag(FLAGS_durability_batch_ms);
  options.vehicle_idle_release_s = absl::GetFlag(FLAGS_vehicle_idle_release_s);
  options.vehicle_defaults_file = absl::GetFlag(FLAGS_vehicle_defaults);
  options.require_routing_header = absl::GetFlag(FLAGS_require_routing_header);
  options.replica_id = absl::GetFlag(FLAGS_replica_id);
  options.metrics_listen = absl::GetFlag(FLAGS_metrics_listen);
  options.tls_cert_file = absl::GetFlag(FLAGS_tls_cert);
  options.tls_key_file = absl::GetFlag(FLAGS_tls_key);
  options.tls_client_ca_file = absl::GetFlag(FLAGS_tls_client_ca);

  auto server = blindspot::server::PlannerServer::BuildAndStart(options);
  if (!server.ok()) {
    std::fprintf(stderr, "blindspot-server: %s\n",
                 server.status().ToString().c_str());
    return 1;
  }
  const std::string& listen = options.listen_address;
  const std::string host = listen.substr(0, listen.rfind(':'));
  if ((*server)->metrics_port() != 0) {
    const std::string& metrics = options.metrics_listen;
    const std::string metrics_host = metrics.substr(0, metrics.rfind(':'));
    std::printf("blindspot-server metrics on http://%s:%d/metrics\n",
                metrics_host.c_str(), (*server)->metrics_port());
  }
  std::printf("blindspot-server replica %s\n", (*server)->replica_id().c_str());
  // Last: scripts wait for this line (the whole rest of it is the address).
  std::printf("blindspot-server listening on %s:%d\n", host.c_str(),
              (*server)->port());
  std::fflush(stdout);

  int signal_number = 0;
  while (sigwait(&signals, &signal_number) != 0) {
  }
  std::fprintf(stderr, "blindspot-server: signal %d, shutting down\n",
               signal_number);
  const absl::Status saved = (*server)->Shutdown(kDrain);
  if (!saved.ok()) {
    std::fprintf(stderr, "blindspot-server: saving at shutdown: %s\n",
                 saved.ToString().c_str());
  }
  return 0;
}
