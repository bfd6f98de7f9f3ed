// blindspot::Client: the C++ client library of the planning service. Typed
// calls on blindspot.v1 messages, a deadline on every call, the routing
// header `x-blindspot-vehicle` on every vehicle call, and retries of the
// idempotent calls (vehicle lifecycle reads and creates, ExportMap, the
// health check) on UNAVAILABLE with exponential backoff. Planning calls
// change the vehicle's state and are never retried.
//
// gRPC statuses come back as absl::Status with the same code and message.
//
// Deadlines and retries: a call's deadline (CallOptions::deadline, else
// ClientOptions::default_deadline) bounds the whole call, retries and
// backoffs included. A retried call makes at most max_attempts attempts,
// waiting initial_backoff, then twice that, ... (at most max_backoff)
// between them, and stops early when the next wait would pass the deadline;
// it returns the last attempt's status. Each wait also resets the channel's
// reconnect backoff, so a server that came up meanwhile is reached on the
// next attempt (not after gRPC's own reconnect backoff of about 1 s).
// Only UNAVAILABLE is retried (never DEADLINE_EXCEEDED). Retried: CreateVehicle
// (idempotent on the id: a retry that finds the vehicle created by a lost first
// attempt answers created = false), GetVehicle, UpdateVehicleConfig,
// DeleteVehicle, ListVehicles, ExportMap, HealthCheck. Never retried:
// UpdateMap, PlanInitial, ClassifyOcclusion, GetBestCandidate, Step, ImportMap.
// A vehicle id with bytes outside printable ASCII cannot travel in the
// routing header: such calls return INVALID_ARGUMENT without being sent.
//
// Usage:
//   ClientOptions options;
//   options.target = "127.0.0.1:50051";
//   absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
//   v1::CreateVehicleRequest create;
//   create.set_vehicle_id("uav1");
//   absl::StatusOr<v1::CreateVehicleResponse> r =
//       (*client)->CreateVehicle(create);
//
// Thread safety: thread-safe; one Client (one channel) may serve many
// threads and vehicles.
#ifndef BLINDSPOT_CLIENT_CLIENT_H_
#define BLINDSPOT_CLIENT_CLIENT_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "blindspot/v1/planner.grpc.pb.h"

namespace grpc {
class Channel;
class ChannelCredentials;
}  // namespace grpc

namespace blindspot {

struct ClientOptions {
  std::string target = "127.0.0.1:50051";  // host:port
  // Deadline of each call unless the call passes its own.
  absl::Duration default_deadline = absl::Seconds(10);
  // Idempotent calls: attempts in all on UNAVAILABLE, and the first backoff
  // (doubled after each attempt).
  int max_attempts = 4;
  absl::Duration initial_backoff = absl::Milliseconds(50);
  // Upper bound of one backoff.
  absl::Duration max_backoff = absl::Seconds(2);
  // Largest message sent or received, bytes.
  int64_t max_message_bytes = 16 << 20;
  // Null: insecure (loopback and test hosts). TLS: TlsChannelCredentials()
  // or ConfigureTls() below.
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  // TLS: the name the server's certificate must carry, instead of the host
  // of target (e.g. target 10.0.0.7:50051, certificate for
  // planner.example). Empty: the host of target. Needs credentials
  // (INVALID_ARGUMENT from Connect otherwise).
  std::string ssl_target_name_override;
};

// PEM files for a TLS channel.
struct TlsFiles {
  // CA certificates that verify the server; empty: gRPC's default roots
  // (GRPC_DEFAULT_SSL_ROOTS_FILE_PATH, else the system's).
  std::string ca_file;
  // The client's certificate chain and (unencrypted) private key, both or
  // neither: the server's mutual TLS asks for them.
  std::string cert_file;
  std::string key_file;
  // Sets ClientOptions::ssl_target_name_override (ConfigureTls only).
  std::string server_name_override;
};

// SSL channel credentials from the files (server_name_override is not part
// of credentials: see ConfigureTls). Reads the files now: NOT_FOUND naming
// the field and file when one does not exist; INVALID_ARGUMENT when one
// cannot be read or holds no PEM certificate / private key, or when only
// one of cert_file and key_file is set. A certificate that does not verify,
// or a key that does not match, shows at connect time: calls end
// UNAVAILABLE.
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> TlsChannelCredentials(
    const TlsFiles& files);

// options->credentials = TlsChannelCredentials(files) and
// options->ssl_target_name_override = files.server_name_override; changes
// nothing on error (the errors of TlsChannelCredentials).
//
//   ClientOptions options;
//   options.target = "127.0.0.1:50051";
//   TlsFiles tls;
//   tls.ca_file = "ca.pem";  // + cert_file, key_file for mutual TLS
//   if (absl::Status s = ConfigureTls(tls, &options); !s.ok()) ...
//   absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
absl::Status ConfigureTls(const TlsFiles& files, ClientOptions* options);

// Per-call options.
struct CallOptions {
  // Overrides ClientOptions::default_deadline when set.
  std::optional<absl::Duration> deadline;
};

class Client {
 public:
  // Creates the channel (does not wait for the server). INVALID_ARGUMENT
  // naming the option when options are out of range (empty target,
  // non-positive default_deadline, max_attempts < 1, negative backoffs,
  // max_message_bytes outside [2048, INT_MAX], ssl_target_name_override
  // without credentials).
  static absl::StatusOr<std::unique_ptr<Client>> Connect(
      const ClientOptions& options);
  Client(std::shared_ptr<grpc::Channel> channel, const ClientOptions& options);

  absl::StatusOr<v1::CreateVehicleResponse> CreateVehicle(
      const v1::CreateVehicleRequest& request, const CallOptions& call = {});
  absl::StatusOr<v1::Vehicle> GetVehicle(const v1::GetVehicleRequest& request,
                                         const CallOptions& call = {});
  absl::StatusOr<v1::Vehicle> UpdateVehicleConfig(
      const v1::UpdateVehicleConfigRequest& request,
      const CallOptions& call = {});
  // NOT_FOUND on a retry (every earlier attempt was UNAVAILABLE) counts as
  // success: the lost first attempt may have deleted the vehicle. So a
  // vehicle that never existed may also report OK when the server was
  // unreachable at first.
  absl::Status DeleteVehicle(const std::string& vehicle_id,
                             const CallOptions& call = {});
  absl::StatusOr<v1::ListVehiclesResponse> ListVehicles(
      const CallOptions& call = {});

  absl::StatusOr<v1::UpdateMapResponse> UpdateMap(
      const v1::UpdateMapRequest& request, const CallOptions& call = {});
  absl::StatusOr<v1::PlanInitialResponse> PlanInitial(
      const v1::PlanInitialRequest& request, const CallOptions& call = {});
  absl::StatusOr<v1::ClassifyOcclusionResponse> ClassifyOcclusion(
      const v1::ClassifyOcclusionRequest& request,
      const CallOptions& call = {});
  absl::StatusOr<v1::GetBestCandidateResponse> GetBestCandidate(
      const v1::GetBestCandidateRequest& request, const CallOptions& call = {});
  absl::StatusOr<v1::StepResponse> Step(const v1::StepRequest& request,
                                        const CallOptions& call = {});

  // The whole .bt file. A retry reads the map again from the start.
  // DATA_LOSS when the chunks disagree on total_bytes or map_revision, or
  // their sizes do not add up to total_bytes.
  absl::StatusOr<std::string> ExportMap(const std::string& vehicle_id,
                                        const CallOptions& call = {});
  // Streams `bt_bytes` in chunks of chunk_bytes (at most
  // max_message_bytes - 1 KiB each; INVALID_ARGUMENT when chunk_bytes <= 0);
  // the first message carries vehicle_id.
  absl::StatusOr<v1::ImportMapResponse> ImportMap(const std::string& vehicle_id,
                                                  const std::string& bt_bytes,
                                                  const CallOptions& call = {},
                                                  int64_t chunk_bytes = 1
                                                                        << 20);

  // grpc.health.v1 Check of `service` ("" = the whole server): OK when
  // SERVING, UNAVAILABLE with the reported status otherwise.
  absl::Status HealthCheck(const std::string& service = "",
                           const CallOptions& call = {});

  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }

 private:
  std::shared_ptr<grpc::Channel> channel_;
  ClientOptions options_;
  std::unique_ptr<v1::PlannerService::Stub> stub_;
};

}  // namespace blindspot

#endif  // BLINDSPOT_CLIENT_CLIENT_H_
