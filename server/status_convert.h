// The one conversion of a status from the core (absl::Status) to the wire
// (grpc::Status), and the service's error log line. The core already gives
// every failure its canonical code (plan_error.h for the planner), and
// absl and gRPC number the canonical codes alike, so the code and the
// message pass through unchanged.
//
// Usage:
//   absl::Status s = session->UpdateMap(frame, stamp_s);
//   LogIfError("UpdateMap", vehicle_id, s);
//   reactor->Finish(ToGrpcStatus(s));
//
// Thread safety: thread-safe (pure functions; log lines are written with
// one fprintf each, so lines of concurrent calls do not interleave).
#ifndef BLINDSPOT_SERVER_STATUS_CONVERT_H_
#define BLINDSPOT_SERVER_STATUS_CONVERT_H_

#include <grpcpp/support/status.h>

#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace blindspot::server {

// Same code and message; OK stays OK.
grpc::Status ToGrpcStatus(const absl::Status& status);

// The inverse (clients and tests).
absl::Status FromGrpcStatus(const grpc::Status& status);

// "INVALID_ARGUMENT", "NOT_FOUND", ... (the canonical upper-case name).
std::string StatusCodeName(absl::StatusCode code);

// One line on stderr when `status` is not OK:
//   blindspot-server: <rpc> vehicle=<id> <CODE>: <message>
void LogIfError(absl::string_view rpc, absl::string_view vehicle_id,
                const absl::Status& status);

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_STATUS_CONVERT_H_
