#include "core/initial/plan_error.h"

#include <array>

#include "absl/strings/cord.h"
#include "absl/strings/str_cat.h"

namespace blindspot::initial {
namespace {

constexpr absl::string_view kPayloadUrl = "type.blindspot/initial.PlanError";

struct ErrorInfo {
  PlanError error;
  const char* name;
  absl::StatusCode code;
  bool start_rejection;  // IsStartRejection
};

constexpr std::array<ErrorInfo, 9> kErrors = {{
    {PlanError::kInvalidRequest, "INVALID_REQUEST",
     absl::StatusCode::kInvalidArgument, true},
    {PlanError::kStartInObstacle, "START_IN_OBSTACLE",
     absl::StatusCode::kFailedPrecondition, true},
    {PlanError::kStartOutsideMap, "START_OUTSIDE_MAP",
     absl::StatusCode::kOutOfRange, true},
    {PlanError::kGoalUnreachable, "GOAL_UNREACHABLE",
     absl::StatusCode::kNotFound, false},
    {PlanError::kNoPath, "NO_PATH", absl::StatusCode::kNotFound, false},
    {PlanError::kSearchLimit, "SEARCH_LIMIT",
     absl::StatusCode::kResourceExhausted, false},
    {PlanError::kOptimizerFailed, "OPTIMIZER_FAILED",
     absl::StatusCode::kAborted, false},
    {PlanError::kInfeasible, "INFEASIBLE", absl::StatusCode::kOutOfRange,
     false},
    {PlanError::kStartCannotAvoid, "START_CANNOT_AVOID",
     absl::StatusCode::kAborted, true},
}};

const ErrorInfo& Info(PlanError error) {
  for (const ErrorInfo& info : kErrors) {
    if (info.error == error) return info;
  }
  return kErrors[0];
}

}  // namespace

const char* PlanErrorName(PlanError error) { return Info(error).name; }

bool IsStartRejection(PlanError error) { return Info(error).start_rejection; }

absl::Status MakePlanError(PlanError error, absl::string_view message) {
  const ErrorInfo& info = Info(error);
  absl::Status status(info.code, absl::StrCat(info.name, ": ", message));
  status.SetPayload(kPayloadUrl, absl::Cord(info.name));
  return status;
}

std::optional<PlanError> GetPlanError(const absl::Status& status) {
  if (status.ok()) return std::nullopt;
  auto payload = status.GetPayload(kPayloadUrl);
  if (!payload) return std::nullopt;
  for (const ErrorInfo& info : kErrors) {
    if (*payload == info.name) return info.error;
  }
  return std::nullopt;
}

}  // namespace blindspot::initial
