#include "server/server.h"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "convert/convert.h"
#include "server/metrics.h"
#include "server/metrics_http.h"
#include "server/planner_service.h"
#include "server/status_convert.h"
#include "server/vehicle_registry.h"
#include "server/worker_pool.h"

#if BLINDSPOT_HAVE_PERSISTENCE
#include "server/persistence.h"
#endif

namespace blindspot::server {

// The wire conversions (convert/convert.h).
using convert::ToSessionConfig;
namespace {

constexpr char kServiceName[] = "blindspot.v1.PlannerService";
constexpr int64_t kMinMessageBytes = 64 << 10;
constexpr int kMaxWorkers = 4096;
constexpr int64_t kImportBytesPerMessageBytes = 64;
constexpr size_t kMaxReplicaIdChars = 256;

// The port of "host:port", or -1 when it is not one.
int PortOf(const std::string& address) {
  const size_t colon = address.rfind(':');
  int port = -1;
  if (address.empty() || colon == std::string::npos ||
      !absl::SimpleAtoi(address.substr(colon + 1), &port) || port < 0 ||
      port > 65535) {
    return -1;
  }
  return port;
}

// "<hostname>:<port>" (the default replica id).
std::string DefaultReplicaId(int port) {
  char host[256] = {};
  if (gethostname(host, sizeof(host) - 1) != 0 || host[0] == '\0') {
    return absl::StrCat("localhost:", port);
  }
  return absl::StrCat(host, ":", port);
}

// "host" of "host:port" ("[::1]" keeps its brackets).
std::string HostOf(const std::string& address) {
  const size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

// The host a local client connects to for a listening host.
std::string ConnectHost(const std::string& listen_host) {
  if (listen_host.empty() || listen_host == "0.0.0.0" ||
      listen_host == "[::]" || listen_host == "::" || listen_host == "*") {
    return "127.0.0.1";
  }
  return listen_host;
}

absl::StatusOr<session::SessionConfig> LoadVehicleDefaults(
    const ServerOptions& options) {
  if (options.vehicle_defaults_file.empty()) {
    return options.base_vehicle_defaults;
  }
  const std::string& path = options.vehicle_defaults_file;
  std::ifstream in(path, std::ios::binary);
  if (!in.is_open()) {
    return absl::InvalidArgumentError(
        absl::StrCat("vehicle_defaults_file '", path, "' cannot be opened"));
  }
  std::stringstream text;
  text << in.rdbuf();
  if (in.bad()) {
    return absl::InvalidArgumentError(
        absl::StrCat("vehicle_defaults_file '", path, "' cannot be read"));
  }
  v1::VehicleConfig config;
  const auto parsed =
      google::protobuf::util::JsonStringToMessage(text.str(), &config);
  if (!parsed.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("vehicle_defaults_file '", path,
                     "' is not a blindspot.v1.VehicleConfig in protobuf JSON: ",
                     std::string(parsed.message())));
  }
  absl::StatusOr<session::SessionConfig> defaults =
      ToSessionConfig(config, options.base_vehicle_defaults);
  if (!defaults.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "vehicle_defaults_file '", path, "': ", defaults.status().message()));
  }
  return defaults;
}

enum class PemKind { kCertificate, kPrivateKey };

// The text of the PEM file `path` given as option `option`: NotFound when
// it does not exist, InvalidArgument when it cannot be read or holds no
// PEM block of `kind` (or an encrypted key, which gRPC cannot use).
absl::StatusOr<std::string> ReadPemFile(const char* option,
                                        const std::string& path, PemKind kind) {
  struct stat info = {};
  if (stat(path.c_str(), &info) != 0) {
    const int error = errno;
    const std::string message =
        absl::StrCat(option, " '", path, "': ", std::strerror(error));
    return error == ENOENT || error == ENOTDIR
               ? absl::NotFoundError(message)
               : absl::InvalidArgumentError(message);
  }
  if (!S_ISREG(info.st_mode)) {
    return absl::InvalidArgumentError(
        absl::StrCat(option, " '", path, "' is not a regular file"));
  }
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  if (in.is_open()) text << in.rdbuf();
  if (!in.is_open() || in.bad()) {
    return absl::InvalidArgumentError(
        absl::StrCat(option, " '", path, "' cannot be read"));
  }
  const std::string pem = text.str();
  if (kind == PemKind::kCertificate) {
    if (pem.find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat(option, " '", path,
                       "' holds no PEM certificate (-----BEGIN "
                       "CERTIFICATE-----)"));
    }
    return pem;
  }
  if (pem.find("-----BEGIN ENCRYPTED PRIVATE KEY-----") != std::string::npos ||
      pem.find("Proc-Type: 4,ENCRYPTED") != std::string::npos) {
    return absl::InvalidArgumentError(absl::StrCat(
        option, " '", path,
        "' is an encrypted private key; give it unencrypted (e.g. openssl "
        "pkey -in KEY -out KEY.plain)"));
  }
  const size_t begin = pem.find("-----BEGIN ");
  if (begin == std::string::npos ||
      pem.find("PRIVATE KEY-----", begin) == std::string::npos) {
    return absl::InvalidArgumentError(absl::StrCat(
        option, " '", path,
        "' holds no PEM private key (-----BEGIN PRIVATE KEY-----)"));
  }
  return pem;
}

// Insecure credentials without tls_cert_file; else TLS with the server's
// certificate and key, and with tls_client_ca_file mutual TLS.
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(
    const ServerOptions& options) {
  if (options.tls_cert_file.empty()) return grpc::InsecureServerCredentials();
  absl::StatusOr<std::string> cert = ReadPemFile(
      "tls_cert_file", options.tls_cert_file, PemKind::kCertificate);
  if (!cert.ok()) return cert.status();
  absl::StatusOr<std::string> key =
      ReadPemFile("tls_key_file", options.tls_key_file, PemKind::kPrivateKey);
  if (!key.ok()) return key.status();
  std::string client_ca;
  if (!options.tls_client_ca_file.empty()) {
    absl::StatusOr<std::string> ca =
        ReadPemFile("tls_client_ca_file", options.tls_client_ca_file,
                    PemKind::kCertificate);
    if (!ca.ok()) return ca.status();
    client_ca = *std::move(ca);
  }
  grpc::SslServerCredentialsOptions ssl(
      client_ca.empty()
          ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
          : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
  ssl.pem_root_certs = std::move(client_ca);
  ssl.pem_key_cert_pairs.push_back({*std::move(key), *std::move(cert)});
  return grpc::SslServerCredentials(ssl);
}

}  // namespace

absl::Status ValidateServerOptions(const ServerOptions& options) {
  const std::string& address = options.listen_address;
  if (PortOf(address) < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "listen_address '", address,
        "' must be host:port with a port in [0, 65535] (0: any free port), "
        "e.g. 127.0.0.1:50051"));
  }
  if (options.workers < 0 || options.workers > kMaxWorkers) {
    return absl::InvalidArgumentError(
        absl::StrCat("workers must be in [0, ", kMaxWorkers,
                     "] (0: one per hardware thread), not ", options.workers));
  }
  if (options.max_vehicles < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_vehicles must be >= 1, not ", options.max_vehicles));
  }
  if (options.max_message_bytes < kMinMessageBytes ||
      options.max_message_bytes > INT_MAX) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_message_bytes must be in [", kMinMessageBytes, ", ",
                     INT_MAX, "], not ", options.max_message_bytes));
  }
  if (options.max_points_per_frame < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_points_per_frame must be >= 1, not ",
                     options.max_points_per_frame));
  }
  if (options.max_import_bytes < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_import_bytes must be >= 0 (0: 64 * "
                     "max_message_bytes), not ",
                     options.max_import_bytes));
  }
  if (!std::isfinite(options.save_interval_s) ||
      options.save_interval_s <= 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("save_interval_s must be finite and > 0, not ",
                     options.save_interval_s));
  }
  if (options.durability != "every_call" && options.durability != "batched") {
    return absl::InvalidArgumentError(
        absl::StrCat("durability must be every_call or batched, not '",
                     options.durability, "'"));
  }
  if (!std::isfinite(options.vehicle_idle_release_s) ||
      options.vehicle_idle_release_s < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("vehicle_idle_release_s must be finite and >= 0 (0: "
                     "never), not ",
                     options.vehicle_idle_release_s));
  }
  if (options.durability_batch_ms < 1 || options.durability_batch_ms > 60000) {
    return absl::InvalidArgumentError(
        absl::StrCat("durability_batch_ms must be in [1, 60000], not ",
                     options.durability_batch_ms));
  }
  if (options.replica_id.size() > kMaxReplicaIdChars ||
      !std::all_of(options.replica_id.begin(), options.replica_id.end(),
                   [](char c) { return c >= 0x20 && c <= 0x7e; })) {
    return absl::InvalidArgumentError(absl::StrCat(
        "replica_id must be at most ", kMaxReplicaIdChars,
        " printable ASCII characters (it is sent as a gRPC header value)"));
  }
  if (!options.metrics_listen.empty()) {
    const std::string& metrics = options.metrics_listen;
    const int metrics_port = PortOf(metrics);
    if (metrics_port < 0 || HostOf(metrics).empty()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "metrics_listen '", metrics,
          "' must be empty (off) or host:port with a port in [0, 65535] "
          "(0: any free port), e.g. 127.0.0.1:9464"));
    }
    if (metrics_port != 0 && metrics_port == PortOf(address) &&
        HostOf(metrics) == HostOf(address)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "metrics_listen '", metrics, "' and listen_address '", address,
          "' must differ (HTTP and gRPC cannot share a port)"));
    }
  }
  if (options.tls_cert_file.empty() != options.tls_key_file.empty()) {
    const bool has_cert = !options.tls_cert_file.empty();
    return absl::InvalidArgumentError(absl::StrCat(
        has_cert ? "tls_key_file" : "tls_cert_file", " is empty but ",
        has_cert ? "tls_cert_file" : "tls_key_file",
        " is set: give both (TLS) or neither (plaintext)"));
  }
  if (!options.tls_client_ca_file.empty() && options.tls_cert_file.empty()) {
    return absl::InvalidArgumentError(
        "tls_client_ca_file (mutual TLS) needs tls_cert_file and "
        "tls_key_file (the server's own certificate and key)");
  }
#if !BLINDSPOT_HAVE_PERSISTENCE
  if (!options.data_dir.empty()) {
    return absl::InvalidArgumentError(
        "data_dir is set but this build has no persistence "
        "(server/persistence.h)");
  }
#endif
  if (absl::Status s =
          session::ValidateSessionConfig(options.base_vehicle_defaults);
      !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("base_vehicle_defaults: ", s.message()));
  }
  return absl::OkStatus();
}

struct PlannerServer::Impl {
  ServerOptions options;
  std::string connect_host;
  int port = 0;
  std::unique_ptr<WorkerPool> pool;
  std::unique_ptr<VehicleRegistry> registry;
#if BLINDSPOT_HAVE_PERSISTENCE
  std::unique_ptr<VehicleStore> store;
#endif
  std::unique_ptr<ServerMetrics> metrics;  // outlives the interceptors
  std::unique_ptr<PlannerService> service;
  std::unique_ptr<grpc::Server> server;     // after service: destroyed first
  std::unique_ptr<MetricsHttpServer> http;  // uses service: destroyed first

  std::thread saver;
  session::SessionConfig vehicle_defaults;
  // Serializes loads and claims (so one vehicle is not loaded twice).
  absl::Mutex load_mu;
  absl::Mutex mu;
  bool saver_stop ABSL_GUARDED_BY(mu) = false;
  bool shutdown_started ABSL_GUARDED_BY(mu) = false;
  bool shutdown_done ABSL_GUARDED_BY(mu) = false;
  absl::Status shutdown_status ABSL_GUARDED_BY(mu);

  bool persistent() const {
#if BLINDSPOT_HAVE_PERSISTENCE
    return store != nullptr;
#else
    return false;
#endif
  }

  // Saves the vehicles whose map revision, trajectory id or config changed
  // since their last save (all of them when `all`), one at a time: each is
  // captured under its lock and written without it. The first error; each
  // one is logged.
  absl::Status SaveVehicles(bool all);
  // Saves, releases and drops the vehicles idle for vehicle_idle_release_s.
  void ReleaseIdleVehicles();
  // A vehicle not in the registry: loaded from the store (see
  // PlannerServiceOptions::load_vehicle).
  absl::StatusOr<std::shared_ptr<VehicleEntry>> LoadVehicle(
      const std::string& vehicle_id);
  absl::StatusOr<std::shared_ptr<VehicleEntry>> ClaimVehicle(
      const std::string& vehicle_id);
  void SaverLoop();
  absl::Status RestoreVehicles(const session::SessionConfig& defaults);
};

absl::Status PlannerServer::Impl::SaveVehicles(bool all) {
  absl::Status first_error;
#if BLINDSPOT_HAVE_PERSISTENCE
  if (store == nullptr) return first_error;
  for (const std::shared_ptr<VehicleEntry>& entry : registry->All()) {
    absl::StatusOr<VehicleRecord> record = absl::UnknownError("not captured");
    VehicleEntry::SaveMark mark;
    {
      absl::MutexLock lock(&entry->mu);
      if (entry->deleted) continue;
      mark = entry->CurrentMark();
      if (!all && entry->saved && *entry->saved == mark) continue;
      record = store->Capture(entry->id, *entry->session);
    }
    absl::Status status = record.ok() ? store->Write(*record) : record.status();
    if (status.ok()) {
      absl::MutexLock lock(&entry->mu);
      if (!entry->deleted) entry->saved = mark;
      continue;
    }
    if (status.code() == absl::StatusCode::kAborted) continue;  // deleted
    LogIfError("save", entry->id, status);
    if (first_error.ok()) first_error = status;
  }
#else
  (void)all;
#endif
  return first_error;
}

void PlannerServer::Impl::SaverLoop() {
  const absl::Duration interval = absl::Seconds(options.save_interval_s);
  for (;;) {
    {
      absl::MutexLock lock(&mu);
      mu.AwaitWithTimeout(absl::Condition(&saver_stop), interval);
      if (saver_stop) return;
    }
    SaveVehicles(/*all=*/false).IgnoreError();  // logged per vehicle
    ReleaseIdleVehicles();
  }
}

void PlannerServer::Impl::ReleaseIdleVehicles() {
#if BLINDSPOT_HAVE_PERSISTENCE
  if (store == nullptr || options.vehicle_idle_release_s <= 0.0) return;
  const int64_t idle_ns =
      static_cast<int64_t>(options.vehicle_idle_release_s * 1e9);
  for (const std::shared_ptr<VehicleEntry>& entry : registry->All()) {
    if (absl::GetCurrentTimeNanos() - entry->last_call_ns.load() < idle_ns) {
      continue;
    }
    absl::MutexLock lock(&entry->mu);
    if (entry->deleted || entry->released) continue;
    // A call resolved it meanwhile: keep it (a queued call holds it).
    if (absl::GetCurrentTimeNanos() - entry->last_call_ns.load() < idle_ns) {
      continue;
    }
    if (absl::Status s = store->Save(entry->id, *entry->session); !s.ok()) {
      LogIfError("release", entry->id, s);
      continue;  // kept; retried next round
    }
    entry->released = true;
    // Under load_mu: a concurrent LoadVehicle must not find the lease still
    // held (and load a second entry) between these two steps.
    absl::MutexLock load_lock(&load_mu);
    registry->Remove(entry);
    store->ReleaseLease(entry->id);
  }
#endif
}

absl::StatusOr<std::shared_ptr<VehicleEntry>> PlannerServer::Impl::LoadVehicle(
    const std::string& vehicle_id) {
#if BLINDSPOT_HAVE_PERSISTENCE
  absl::MutexLock lock(&load_mu);
  if (std::shared_ptr<VehicleEntry> found = registry->Find(vehicle_id)) {
    return found;  // loaded by a concurrent call
  }
  if (registry->size() >= registry->max_vehicles()) {
    return absl::ResourceExhaustedError(absl::StrCat(
        "vehicle '", vehicle_id, "' is stored but this server holds ",
        registry->max_vehicles(), " vehicles, its limit (max_vehicles)"));
  }
  std::vector<std::string> warnings;
  absl::StatusOr<StoredVehicle> stored =
      store->Load(vehicle_id, vehicle_defaults, &warnings);
  for (const std::string& warning : warnings) {
    std::fprintf(stderr, "blindspot-server: load: %s\n", warning.c_str());
  }
  if (!stored.ok()) {
    if (absl::IsNotFound(stored.status())) {
      return absl::NotFoundError(
          absl::StrCat("vehicle '", vehicle_id, "' not found"));
    }
    return stored.status();
  }
  auto entry = std::make_shared<VehicleEntry>(
      stored->vehicle_id, std::move(stored->session), pool.get());
  {
    absl::MutexLock entry_lock(&entry->mu);
    entry->saved = entry->CurrentMark();
  }
  absl::StatusOr<VehicleRegistry::Inserted> inserted = registry->Insert(entry);
  if (!inserted.ok()) {
    store->ReleaseLease(vehicle_id);
    return inserted.status();
  }
  return inserted->entry;
#else
  return absl::NotFoundError(
      absl::StrCat("vehicle '", vehicle_id, "' not found"));
#endif
}

absl::StatusOr<std::shared_ptr<VehicleEntry>> PlannerServer::Impl::ClaimVehicle(
    const std::string& vehicle_id) {
#if BLINDSPOT_HAVE_PERSISTENCE
  if (store->IsStored(vehicle_id)) return LoadVehicle(vehicle_id);
  absl::ReleasableMutexLock lock(&load_mu);
  if (std::shared_ptr<VehicleEntry> found = registry->Find(vehicle_id)) {
    return found;
  }
  if (absl::Status s = store->AcquireLease(vehicle_id); !s.ok()) return s;
  // Stored by another replica between the check and the lease: load it.
  if (store->IsStored(vehicle_id)) {
    store->ReleaseLease(vehicle_id);
    lock.Release();
    return LoadVehicle(vehicle_id);
  }
  return std::shared_ptr<VehicleEntry>();
#else
  (void)vehicle_id;
  return std::shared_ptr<VehicleEntry>();
#endif
}

absl::Status PlannerServer::Impl::RestoreVehicles(
    const session::SessionConfig& defaults) {
#if BLINDSPOT_HAVE_PERSISTENCE
  if (options.data_dir.empty()) return absl::OkStatus();
  StoreOptions store_options;
  store_options.durability = options.durability == "batched"
                                 ? Durability::kBatched
                                 : Durability::kEveryCall;
  store_options.batch_interval =
      absl::Milliseconds(options.durability_batch_ms);
  store_options.holder = options.replica_id;  // empty: hostname:pid
  absl::StatusOr<std::unique_ptr<VehicleStore>> opened =
      VehicleStore::Open(options.data_dir, store_options);
  if (!opened.ok()) {
    return absl::Status(opened.status().code(),
                        absl::StrCat("data_dir '", options.data_dir,
                                     "': ", opened.status().message()));
  }
  store = *std::move(opened);
  // Vehicles load on their first call (LoadVehicle): with a shared data
  // dir, the first replica up must not take them all.
  vehicle_defaults = defaults;
  return absl::OkStatus();
#else
  (void)defaults;
  return absl::OkStatus();
#endif
}

absl::StatusOr<std::unique_ptr<PlannerServer>> PlannerServer::BuildAndStart(
    const ServerOptions& options) {
  if (absl::Status s = ValidateServerOptions(options); !s.ok()) return s;
  absl::StatusOr<session::SessionConfig> defaults =
      LoadVehicleDefaults(options);
  if (!defaults.ok()) return defaults.status();
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
      MakeServerCredentials(options);
  if (!credentials.ok()) return credentials.status();

  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->connect_host = ConnectHost(HostOf(options.listen_address));
  const int workers =
      options.workers > 0
          ? options.workers
          : std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  impl->pool = std::make_unique<WorkerPool>(workers);
  impl->registry = std::make_unique<VehicleRegistry>(options.max_vehicles);
  if (absl::Status s = impl->RestoreVehicles(*defaults); !s.ok()) return s;

  PlannerServiceOptions service_options;
  service_options.max_points_per_frame = options.max_points_per_frame;
  service_options.max_message_bytes = options.max_message_bytes;
  service_options.max_import_bytes =
      options.max_import_bytes > 0
          ? options.max_import_bytes
          : kImportBytesPerMessageBytes * options.max_message_bytes;
  service_options.require_routing_header = options.require_routing_header;
  service_options.vehicle_defaults = *defaults;
  impl->metrics = std::make_unique<ServerMetrics>();
  service_options.metrics = impl->metrics.get();
  // Known before the bind: set now, so that no response goes without it.
  if (!options.replica_id.empty()) {
    impl->metrics->replica_id().Set(options.replica_id);
  }
#if BLINDSPOT_HAVE_PERSISTENCE
  if (impl->store != nullptr) {
    VehicleStore* store = impl->store.get();
    service_options.remove_stored_vehicle = [store](const std::string& id) {
      return store->Remove(id);
    };
    Impl* raw = impl.get();
    service_options.load_vehicle = [raw](const std::string& id) {
      return raw->LoadVehicle(id);
    };
    service_options.claim_vehicle = [raw](const std::string& id) {
      return raw->ClaimVehicle(id);
    };
    // A change the log cannot replay (ImportMap, UpdateVehicleConfig bump
    // `edits`) since the last save: the append writes a snapshot instead.
    service_options.log_map_update =
        [store](VehicleEntry& entry, double stamp_s,
                const map::Index3& window_origin_before,
                const v1::PointCloud* point_cloud,
                const v1::DepthImage* depth_image)
            ABSL_NO_THREAD_SAFETY_ANALYSIS {
              if (entry.saved && entry.saved->edits == entry.edits) {
                return store->AppendMapUpdate(entry.id, *entry.session, stamp_s,
                                              window_origin_before, point_cloud,
                                              depth_image);
              }
              // Never saved, or changed since: the session holds the
              // update, a snapshot makes it (and the change) durable.
              const VehicleEntry::SaveMark mark = entry.CurrentMark();
              absl::Status saved = store->Save(entry.id, *entry.session);
              if (!saved.ok()) {
                return absl::UnavailableError(absl::StrCat(
                    "vehicle '", entry.id,
                    "': update applied but not durable: ", saved.message()));
              }
              entry.saved = mark;
              return absl::OkStatus();
            };
  }
#endif
  impl->service = std::make_unique<PlannerService>(
      service_options, impl->registry.get(), impl->pool.get());

  // Before gRPC, so that a metrics port in use fails the start before any
  // call is accepted (on a gRPC failure, destroying impl stops it).
  if (!options.metrics_listen.empty()) {
    PlannerService* service = impl->service.get();
    absl::StatusOr<std::unique_ptr<MetricsHttpServer>> http =
        MetricsHttpServer::Start(options.metrics_listen, [service] {
          v1::ServerStats stats;
          service->CollectServerStats(/*include_vehicles=*/true, &stats);
          return RenderPrometheusText(stats);
        });
    if (!http.ok()) return http.status();
    impl->http = *std::move(http);
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  // A second server on the same port would split the vehicles between two
  // processes at random: make the bind fail instead.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.AddListeningPort(options.listen_address, *credentials, &impl->port);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(options.max_message_bytes));
  builder.RegisterService(impl->service.get());
  builder.experimental().SetInterceptorCreators(
      MakeMetricsInterceptorCreators(impl->metrics.get()));
  impl->server = builder.BuildAndStart();
  if (impl->server == nullptr || impl->port == 0) {
    if (impl->server != nullptr) impl->server->Shutdown();
    const char* tls_hint =
        options.tls_cert_file.empty()
            ? ""
            : ", or tls_key_file is not the key of tls_cert_file";
    return absl::UnavailableError(
        absl::StrCat("listen_address '", options.listen_address,
                     "': cannot listen there (port in use or not a local "
                     "address",
                     tls_hint, ")"));
  }
  // With port 0 and no replica_id, calls in the instant before this line
  // go without the header (only a port picked at start is unknown before).
  if (options.replica_id.empty()) {
    impl->metrics->replica_id().Set(DefaultReplicaId(impl->port));
  }
  grpc::HealthCheckServiceInterface* health =
      impl->server->GetHealthCheckService();
  if (health != nullptr) {
    health->SetServingStatus("", true);
    health->SetServingStatus(kServiceName, true);
  }
  if (impl->persistent()) {
    Impl* raw = impl.get();
    impl->saver = std::thread([raw] { raw->SaverLoop(); });
  }
  return std::unique_ptr<PlannerServer>(new PlannerServer(std::move(impl)));
}

PlannerServer::PlannerServer(std::unique_ptr<Impl> impl)
    : impl_(std::move(impl)) {}

PlannerServer::~PlannerServer() {
  Shutdown(absl::ZeroDuration()).IgnoreError();  // logged per vehicle
}

int PlannerServer::port() const { return impl_->port; }

std::string PlannerServer::address() const {
  return absl::StrCat(impl_->connect_host, ":", impl_->port);
}

int PlannerServer::num_vehicles() const { return impl_->registry->size(); }

int PlannerServer::metrics_port() const {
  return impl_->http != nullptr ? impl_->http->port() : 0;
}

std::string PlannerServer::replica_id() const {
  return std::string(impl_->metrics->replica_id().Get());
}

WorkerPool& PlannerServer::worker_pool_for_testing() { return *impl_->pool; }

absl::Status PlannerServer::Shutdown(absl::Duration drain) {
  Impl& impl = *impl_;
  {
    absl::MutexLock lock(&impl.mu);
    if (impl.shutdown_started) {
      impl.mu.Await(absl::Condition(&impl.shutdown_done));
      return impl.shutdown_status;
    }
    impl.shutdown_started = true;
  }
  // First, while the service it reads is whole.
  if (impl.http != nullptr) impl.http->Stop();
  if (grpc::HealthCheckServiceInterface* health =
          impl.server->GetHealthCheckService()) {
    health->SetServingStatus(false);  // every service NOT_SERVING
  }
  // Stops accepting calls; queued and running calls finish until the
  // deadline, then gRPC cancels them (queued ones then end at once, as
  // CANCELLED). The workers keep running until every call has finished.
  impl.server->Shutdown(absl::ToChronoTime(absl::Now() + drain));
  impl.pool->Stop();
  impl.server->Wait();
  if (impl.saver.joinable()) {
    {
      absl::MutexLock lock(&impl.mu);
      impl.saver_stop = true;
    }
    impl.saver.join();
  }
  absl::Status status = impl.SaveVehicles(/*all=*/true);
  absl::MutexLock lock(&impl.mu);
  impl.shutdown_status = status;
  impl.shutdown_done = true;
  return status;
}

void PlannerServer::Wait() {
  absl::MutexLock lock(&impl_->mu);
  impl_->mu.Await(absl::Condition(&impl_->shutdown_done));
}

}  // namespace blindspot::server
