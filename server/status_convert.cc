#include "server/status_convert.h"

#include "absl/strings/escaping.h"
#include "absl/strings/str_format.h"

namespace blindspot::server {

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()),
                      std::string(status.message()));
}

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      status.error_message());
}

std::string StatusCodeName(absl::StatusCode code) {
  return absl::StatusCodeToString(code);
}

void LogIfError(absl::string_view rpc, absl::string_view vehicle_id,
                const absl::Status& status) {
  if (status.ok()) return;
  // The id may be the client's invalid one: printable and bounded.
  constexpr size_t kMaxIdInLog = 128;
  std::string id = absl::CHexEscape(vehicle_id.substr(0, kMaxIdInLog));
  if (vehicle_id.size() > kMaxIdInLog) id += "...";
  absl::FPrintF(stderr, "blindspot-server: %s vehicle=%s %s: %s\n", rpc, id,
                StatusCodeName(status.code()), status.message());
}

}  // namespace blindspot::server
