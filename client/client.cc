#include "client/client.h"

#include <grpcpp/grpcpp.h>
#include <grpcpp/security/credentials.h>
#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cstddef>
#include <cstring>
#include <fstream>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace blindspot {
namespace {

constexpr char kVehicleHeader[] = "x-blindspot-vehicle";
// Room for the vehicle id and the framing of an ImportMapRequest beside its
// data, bytes.
constexpr int64_t kImportOverheadBytes = 1024;

absl::Status FromGrpc(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  // grpc::StatusCode and absl::StatusCode share the values of google.rpc.Code.
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      status.error_message());
}

absl::Status ValidateOptions(const ClientOptions& options) {
  if (options.target.empty()) {
    return absl::InvalidArgumentError("target must be host:port, got \"\"");
  }
  if (options.default_deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("default_deadline must be positive, got ",
                     absl::FormatDuration(options.default_deadline)));
  }
  if (options.max_attempts < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "max_attempts must be at least 1, got ", options.max_attempts));
  }
  if (options.initial_backoff < absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("initial_backoff must not be negative, got ",
                     absl::FormatDuration(options.initial_backoff)));
  }
  if (options.max_backoff < options.initial_backoff) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_backoff (", absl::FormatDuration(options.max_backoff),
                     ") must be at least initial_backoff (",
                     absl::FormatDuration(options.initial_backoff), ")"));
  }
  if (options.max_message_bytes < 2 * kImportOverheadBytes ||
      options.max_message_bytes > INT_MAX) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_message_bytes must be in [", 2 * kImportOverheadBytes,
                     ", ", INT_MAX, "], got ", options.max_message_bytes));
  }
  if (!options.ssl_target_name_override.empty() &&
      options.credentials == nullptr) {
    return absl::InvalidArgumentError(
        "ssl_target_name_override needs TLS credentials (credentials is "
        "null: the channel is insecure)");
  }
  return absl::OkStatus();
}

// The text of the PEM file `path` of TlsFiles field `field`: NOT_FOUND
// when it does not exist, INVALID_ARGUMENT when it cannot be read or holds
// no "-----BEGIN ..." line ending in `marker`.
absl::StatusOr<std::string> ReadPemFile(const char* field,
                                        const std::string& path,
                                        const char* marker) {
  struct stat info = {};
  if (stat(path.c_str(), &info) != 0) {
    const int error = errno;
    const std::string message = absl::StrCat("TlsFiles.", field, " '", path,
                                             "': ", std::strerror(error));
    return error == ENOENT || error == ENOTDIR
               ? absl::NotFoundError(message)
               : absl::InvalidArgumentError(message);
  }
  if (!S_ISREG(info.st_mode)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "TlsFiles.", field, " '", path, "' is not a regular file"));
  }
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  if (in.is_open()) text << in.rdbuf();
  if (!in.is_open() || in.bad()) {
    return absl::InvalidArgumentError(
        absl::StrCat("TlsFiles.", field, " '", path, "' cannot be read"));
  }
  std::string pem = text.str();
  const size_t begin = pem.find("-----BEGIN ");
  if (begin == std::string::npos ||
      pem.find(absl::StrCat(marker, "-----"), begin) == std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat("TlsFiles.", field, " '", path, "' holds no PEM ", marker,
                     " (-----BEGIN ", marker, "-----)"));
  }
  if (pem.find("-----BEGIN ENCRYPTED PRIVATE KEY-----") != std::string::npos ||
      pem.find("Proc-Type: 4,ENCRYPTED") != std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat("TlsFiles.", field, " '", path,
                     "' is encrypted; gRPC needs the key unencrypted"));
  }
  return pem;
}

// gRPC rejects (by aborting the process) header values with bytes outside
// printable ASCII, so such ids are refused here; the server checks the rest
// of the id rules.
absl::Status CheckHeaderValue(const std::string& vehicle_id) {
  for (size_t i = 0; i < vehicle_id.size(); ++i) {
    const auto c = static_cast<unsigned char>(vehicle_id[i]);
    if (c < 0x20 || c > 0x7e) {
      return absl::InvalidArgumentError(absl::StrCat(
          "vehicle_id: byte ", i, " (0x", absl::Hex(c, absl::kZeroPad2),
          ") cannot be sent in the ", kVehicleHeader,
          " header; ids are 1-128 characters of [A-Za-z0-9._-]"));
    }
  }
  return absl::OkStatus();
}

// When the call must end: now + the call's deadline (or the default).
absl::StatusOr<absl::Time> CallDeadline(const ClientOptions& options,
                                        const CallOptions& call) {
  const absl::Duration budget =
      call.deadline.value_or(options.default_deadline);
  if (budget <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("CallOptions.deadline must be positive, got ",
                     absl::FormatDuration(budget)));
  }
  return absl::Now() + budget;
}

// One attempt's context: the call's deadline and, for vehicle calls, the
// routing header.
void PrepareContext(absl::Time deadline, const std::string* vehicle_id,
                    grpc::ClientContext* context) {
  if (deadline != absl::InfiniteFuture()) {
    context->set_deadline(absl::ToChronoTime(deadline));
  }
  if (vehicle_id != nullptr) context->AddMetadata(kVehicleHeader, *vehicle_id);
}

enum class Retry { kNever, kOnUnavailable };

// Runs `attempt(context, attempt_index)` once, or (kOnUnavailable) again
// after each UNAVAILABLE with exponential backoff until it returns anything
// else, max_attempts is reached or the next backoff would pass the deadline.
// Before each backoff the channel's reconnect backoff is reset so that the
// channel tries to reconnect during the wait instead of after gRPC's own
// (much longer) reconnect backoff. Returns the last attempt's status.
template <typename Attempt>
absl::Status RunCall(grpc::Channel* channel, const ClientOptions& options,
                     const CallOptions& call, Retry retry,
                     const std::string* vehicle_id, Attempt attempt) {
  if (vehicle_id != nullptr) {
    if (absl::Status s = CheckHeaderValue(*vehicle_id); !s.ok()) return s;
  }
  absl::StatusOr<absl::Time> deadline = CallDeadline(options, call);
  if (!deadline.ok()) return deadline.status();

  const int max_attempts = retry == Retry::kNever ? 1 : options.max_attempts;
  absl::Duration backoff = options.initial_backoff;
  absl::Status status;
  for (int i = 0; i < max_attempts; ++i) {
    grpc::ClientContext context;
    PrepareContext(*deadline, vehicle_id, &context);
    status = FromGrpc(attempt(&context, i));
    if (status.code() != absl::StatusCode::kUnavailable) return status;
    if (i + 1 == max_attempts) break;
    const absl::Duration wait = std::min(backoff, options.max_backoff);
    if (absl::Now() + wait >= *deadline) break;
    grpc::experimental::ChannelResetConnectionBackoff(channel);
    absl::SleepFor(wait);
    backoff *= 2;
  }
  return status;
}

template <typename Response, typename Attempt>
absl::StatusOr<Response> RunUnary(grpc::Channel* channel,
                                  const ClientOptions& options,
                                  const CallOptions& call, Retry retry,
                                  const std::string* vehicle_id,
                                  Attempt attempt) {
  Response response;
  absl::Status status = RunCall(channel, options, call, retry, vehicle_id,
                                [&](grpc::ClientContext* context, int) {
                                  response.Clear();
                                  return attempt(context, &response);
                                });
  if (!status.ok()) return status;
  return response;
}

}  // namespace

absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> TlsChannelCredentials(
    const TlsFiles& files) {
  if (files.cert_file.empty() != files.key_file.empty()) {
    const bool has_cert = !files.cert_file.empty();
    return absl::InvalidArgumentError(
        absl::StrCat("TlsFiles.", has_cert ? "key_file" : "cert_file",
                     " is empty but ", has_cert ? "cert_file" : "key_file",
                     " is set: a client certificate needs both (or neither)"));
  }
  grpc::SslCredentialsOptions ssl;
  if (!files.ca_file.empty()) {
    absl::StatusOr<std::string> ca =
        ReadPemFile("ca_file", files.ca_file, "CERTIFICATE");
    if (!ca.ok()) return ca.status();
    ssl.pem_root_certs = *std::move(ca);
  }
  if (!files.cert_file.empty()) {
    absl::StatusOr<std::string> cert =
        ReadPemFile("cert_file", files.cert_file, "CERTIFICATE");
    if (!cert.ok()) return cert.status();
    absl::StatusOr<std::string> key =
        ReadPemFile("key_file", files.key_file, "PRIVATE KEY");
    if (!key.ok()) return key.status();
    ssl.pem_cert_chain = *std::move(cert);
    ssl.pem_private_key = *std::move(key);
  }
  std::shared_ptr<grpc::ChannelCredentials> credentials =
      grpc::SslCredentials(ssl);
  if (credentials == nullptr) {
    return absl::InvalidArgumentError(
        "TlsFiles: gRPC could not create SSL credentials from them");
  }
  return credentials;
}

absl::Status ConfigureTls(const TlsFiles& files, ClientOptions* options) {
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> credentials =
      TlsChannelCredentials(files);
  if (!credentials.ok()) return credentials.status();
  options->credentials = *std::move(credentials);
  options->ssl_target_name_override = files.server_name_override;
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<Client>> Client::Connect(
    const ClientOptions& options) {
  if (absl::Status s = ValidateOptions(options); !s.ok()) return s;
  grpc::ChannelArguments args;
  args.SetMaxSendMessageSize(static_cast<int>(options.max_message_bytes));
  args.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  if (!options.ssl_target_name_override.empty()) {
    args.SetSslTargetNameOverride(options.ssl_target_name_override);
  }
  std::shared_ptr<grpc::ChannelCredentials> credentials =
      options.credentials != nullptr ? options.credentials
                                     : grpc::InsecureChannelCredentials();
  std::shared_ptr<grpc::Channel> channel =
      grpc::CreateCustomChannel(options.target, credentials, args);
  if (channel == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(
        "target: cannot create a channel to \"", options.target, "\""));
  }
  return std::make_unique<Client>(std::move(channel), options);
}

Client::Client(std::shared_ptr<grpc::Channel> channel,
               const ClientOptions& options)
    : channel_(std::move(channel)),
      options_(options),
      stub_(v1::PlannerService::NewStub(channel_)) {}

absl::StatusOr<v1::CreateVehicleResponse> Client::CreateVehicle(
    const v1::CreateVehicleRequest& request, const CallOptions& call) {
  return RunUnary<v1::CreateVehicleResponse>(
      channel_.get(), options_, call, Retry::kOnUnavailable,
      &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::CreateVehicleResponse* response) {
        return stub_->CreateVehicle(context, request, response);
      });
}

absl::StatusOr<v1::Vehicle> Client::GetVehicle(
    const v1::GetVehicleRequest& request, const CallOptions& call) {
  return RunUnary<v1::Vehicle>(
      channel_.get(), options_, call, Retry::kOnUnavailable,
      &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::Vehicle* response) {
        return stub_->GetVehicle(context, request, response);
      });
}

absl::StatusOr<v1::Vehicle> Client::UpdateVehicleConfig(
    const v1::UpdateVehicleConfigRequest& request, const CallOptions& call) {
  return RunUnary<v1::Vehicle>(
      channel_.get(), options_, call, Retry::kOnUnavailable,
      &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::Vehicle* response) {
        return stub_->UpdateVehicleConfig(context, request, response);
      });
}

absl::Status Client::DeleteVehicle(const std::string& vehicle_id,
                                   const CallOptions& call) {
  v1::DeleteVehicleRequest request;
  request.set_vehicle_id(vehicle_id);
  return RunCall(
      channel_.get(), options_, call, Retry::kOnUnavailable, &vehicle_id,
      [&](grpc::ClientContext* context, int attempt) {
        v1::DeleteVehicleResponse response;
        grpc::Status status = stub_->DeleteVehicle(context, request, &response);
        // Every earlier attempt was UNAVAILABLE: it may have deleted the
        // vehicle without the answer reaching us.
        if (attempt > 0 && status.error_code() == grpc::StatusCode::NOT_FOUND) {
          return grpc::Status::OK;
        }
        return status;
      });
}

absl::StatusOr<v1::ListVehiclesResponse> Client::ListVehicles(
    const CallOptions& call) {
  const v1::ListVehiclesRequest request;
  return RunUnary<v1::ListVehiclesResponse>(
      channel_.get(), options_, call, Retry::kOnUnavailable, nullptr,
      [&](grpc::ClientContext* context, v1::ListVehiclesResponse* response) {
        return stub_->ListVehicles(context, request, response);
      });
}

absl::StatusOr<v1::UpdateMapResponse> Client::UpdateMap(
    const v1::UpdateMapRequest& request, const CallOptions& call) {
  return RunUnary<v1::UpdateMapResponse>(
      channel_.get(), options_, call, Retry::kNever, &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::UpdateMapResponse* response) {
        return stub_->UpdateMap(context, request, response);
      });
}

absl::StatusOr<v1::PlanInitialResponse> Client::PlanInitial(
    const v1::PlanInitialRequest& request, const CallOptions& call) {
  return RunUnary<v1::PlanInitialResponse>(
      channel_.get(), options_, call, Retry::kNever, &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::PlanInitialResponse* response) {
        return stub_->PlanInitial(context, request, response);
      });
}

absl::StatusOr<v1::ClassifyOcclusionResponse> Client::ClassifyOcclusion(
    const v1::ClassifyOcclusionRequest& request, const CallOptions& call) {
  return RunUnary<v1::ClassifyOcclusionResponse>(
      channel_.get(), options_, call, Retry::kNever, &request.vehicle_id(),
      [&](grpc::ClientContext* context,
          v1::ClassifyOcclusionResponse* response) {
        return stub_->ClassifyOcclusion(context, request, response);
      });
}

absl::StatusOr<v1::GetBestCandidateResponse> Client::GetBestCandidate(
    const v1::GetBestCandidateRequest& request, const CallOptions& call) {
  return RunUnary<v1::GetBestCandidateResponse>(
      channel_.get(), options_, call, Retry::kNever, &request.vehicle_id(),
      [&](grpc::ClientContext* context,
          v1::GetBestCandidateResponse* response) {
        return stub_->GetBestCandidate(context, request, response);
      });
}

absl::StatusOr<v1::StepResponse> Client::Step(const v1::StepRequest& request,
                                              const CallOptions& call) {
  return RunUnary<v1::StepResponse>(
      channel_.get(), options_, call, Retry::kNever, &request.vehicle_id(),
      [&](grpc::ClientContext* context, v1::StepResponse* response) {
        return stub_->Step(context, request, response);
      });
}

absl::StatusOr<std::string> Client::ExportMap(const std::string& vehicle_id,
                                              const CallOptions& call) {
  v1::ExportMapRequest request;
  request.set_vehicle_id(vehicle_id);
  // The server's default chunk (1 MiB) unless our receive limit is smaller.
  request.set_chunk_bytes(static_cast<uint32_t>(std::min<int64_t>(
      int64_t{1} << 20, options_.max_message_bytes - kImportOverheadBytes)));
  std::string bytes;
  uint64_t total_bytes = 0;
  uint64_t map_revision = 0;
  std::string mismatch;
  absl::Status status = RunCall(
      channel_.get(), options_, call, Retry::kOnUnavailable, &vehicle_id,
      [&](grpc::ClientContext* context, int) {
        // A retry starts over: the map is read again as a whole.
        bytes.clear();
        mismatch.clear();
        total_bytes = 0;
        map_revision = 0;
        std::unique_ptr<grpc::ClientReader<v1::MapChunk>> reader =
            stub_->ExportMap(context, request);
        v1::MapChunk chunk;
        int64_t index = 0;
        while (reader->Read(&chunk)) {
          if (index == 0) {
            total_bytes = chunk.total_bytes();
            map_revision = chunk.map_revision();
          } else if (mismatch.empty() &&
                     (chunk.total_bytes() != total_bytes ||
                      chunk.map_revision() != map_revision)) {
            mismatch = absl::StrCat(
                "ExportMap: chunk ", index, " has total_bytes ",
                chunk.total_bytes(), " and map_revision ", chunk.map_revision(),
                ", chunk 0 had ", total_bytes, " and ", map_revision);
          }
          bytes.append(chunk.data());
          ++index;
        }
        return reader->Finish();
      });
  if (!status.ok()) return status;
  if (!mismatch.empty()) return absl::DataLossError(mismatch);
  if (bytes.size() != total_bytes) {
    return absl::DataLossError(
        absl::StrCat("ExportMap: received ", bytes.size(),
                     " bytes, total_bytes says ", total_bytes));
  }
  return bytes;
}

absl::StatusOr<v1::ImportMapResponse> Client::ImportMap(
    const std::string& vehicle_id, const std::string& bt_bytes,
    const CallOptions& call, int64_t chunk_bytes) {
  if (chunk_bytes <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("chunk_bytes must be positive, got ", chunk_bytes));
  }
  // Each message must fit the channel's message size limit.
  const size_t chunk = static_cast<size_t>(std::min<int64_t>(
      chunk_bytes, options_.max_message_bytes - kImportOverheadBytes));
  v1::ImportMapResponse response;
  absl::Status status = RunCall(
      channel_.get(), options_, call, Retry::kNever, &vehicle_id,
      [&](grpc::ClientContext* context, int) {
        std::unique_ptr<grpc::ClientWriter<v1::ImportMapRequest>> writer =
            stub_->ImportMap(context, &response);
        size_t offset = 0;
        do {
          v1::ImportMapRequest message;
          if (offset == 0) message.set_vehicle_id(vehicle_id);
          const size_t n = std::min(chunk, bt_bytes.size() - offset);
          message.set_data(bt_bytes.data() + offset, n);
          offset += n;
          // false: the stream is broken; Finish() says why.
          if (!writer->Write(message)) break;
        } while (offset < bt_bytes.size());
        writer->WritesDone();
        return writer->Finish();
      });
  if (!status.ok()) return status;
  return response;
}

absl::Status Client::HealthCheck(const std::string& service,
                                 const CallOptions& call) {
  std::unique_ptr<grpc::health::v1::Health::Stub> health =
      grpc::health::v1::Health::NewStub(channel_);
  grpc::health::v1::HealthCheckRequest request;
  request.set_service(service);
  grpc::health::v1::HealthCheckResponse response;
  absl::Status status =
      RunCall(channel_.get(), options_, call, Retry::kOnUnavailable, nullptr,
              [&](grpc::ClientContext* context, int) {
                response.Clear();
                return health->Check(context, request, &response);
              });
  if (!status.ok()) return status;
  if (response.status() != grpc::health::v1::HealthCheckResponse::SERVING) {
    return absl::UnavailableError(
        absl::StrCat("health: service \"", service, "\" is ",
                     grpc::health::v1::HealthCheckResponse::ServingStatus_Name(
                         response.status())));
  }
  return absl::OkStatus();
}

}  // namespace blindspot
