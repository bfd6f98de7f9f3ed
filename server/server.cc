#include "server/server.h"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include <algorithm>
#include <climits>
#include <cmath>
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
#include "server/convert.h"
#include "server/planner_service.h"
#include "server/status_convert.h"
#include "server/vehicle_registry.h"
#include "server/worker_pool.h"

#if BLINDSPOT_HAVE_PERSISTENCE
#include "server/persistence.h"
#endif

namespace blindspot::server {
namespace {

constexpr char kServiceName[] = "blindspot.v1.PlannerService";
constexpr int64_t kMinMessageBytes = 64 << 10;
constexpr int kMaxWorkers = 4096;
constexpr int64_t kImportBytesPerMessageBytes = 64;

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

}  // namespace

absl::Status ValidateServerOptions(const ServerOptions& options) {
  const std::string& address = options.listen_address;
  const size_t colon = address.rfind(':');
  int port = -1;
  if (address.empty() || colon == std::string::npos ||
      !absl::SimpleAtoi(address.substr(colon + 1), &port) || port < 0 ||
      port > 65535) {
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
  std::unique_ptr<PlannerService> service;
  std::unique_ptr<grpc::Server> server;  // after service: destroyed first

  std::thread saver;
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
  }
}

absl::Status PlannerServer::Impl::RestoreVehicles(
    const session::SessionConfig& defaults) {
#if BLINDSPOT_HAVE_PERSISTENCE
  if (options.data_dir.empty()) return absl::OkStatus();
  absl::StatusOr<std::unique_ptr<VehicleStore>> opened =
      VehicleStore::Open(options.data_dir);
  if (!opened.ok()) {
    return absl::Status(opened.status().code(),
                        absl::StrCat("data_dir '", options.data_dir,
                                     "': ", opened.status().message()));
  }
  store = *std::move(opened);
  std::vector<std::string> warnings;
  absl::StatusOr<std::vector<StoredVehicle>> vehicles =
      store->LoadAll(defaults, &warnings);
  for (const std::string& warning : warnings) {
    std::fprintf(stderr, "blindspot-server: restore: %s\n", warning.c_str());
  }
  if (!vehicles.ok()) return vehicles.status();
  if (static_cast<int>(vehicles->size()) > options.max_vehicles) {
    return absl::FailedPreconditionError(absl::StrCat(
        "data_dir '", options.data_dir, "' holds ", vehicles->size(),
        " vehicles, more than max_vehicles (", options.max_vehicles, ")"));
  }
  for (StoredVehicle& stored : *vehicles) {
    auto entry = std::make_shared<VehicleEntry>(
        stored.vehicle_id, std::move(stored.session), pool.get());
    {
      absl::MutexLock lock(&entry->mu);
      entry->saved = entry->CurrentMark();
    }
    absl::StatusOr<VehicleRegistry::Inserted> inserted =
        registry->Insert(entry);
    if (!inserted.ok()) return inserted.status();
  }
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
#if BLINDSPOT_HAVE_PERSISTENCE
  if (impl->store != nullptr) {
    VehicleStore* store = impl->store.get();
    service_options.remove_stored_vehicle = [store](const std::string& id) {
      return store->Remove(id);
    };
  }
#endif
  impl->service = std::make_unique<PlannerService>(
      service_options, impl->registry.get(), impl->pool.get());

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  // A second server on the same port would split the vehicles between two
  // processes at random: make the bind fail instead.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.AddListeningPort(options.listen_address,
                           grpc::InsecureServerCredentials(), &impl->port);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(options.max_message_bytes));
  builder.RegisterService(impl->service.get());
  impl->server = builder.BuildAndStart();
  if (impl->server == nullptr || impl->port == 0) {
    if (impl->server != nullptr) impl->server->Shutdown();
    return absl::UnavailableError(
        absl::StrCat("listen_address '", options.listen_address,
                     "': cannot listen there (port in use or not a local "
                     "address)"));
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
