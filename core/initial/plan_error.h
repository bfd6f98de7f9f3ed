// Typed failures of the initial planner. Every failure is an absl::Status
// whose canonical code suits a service boundary and whose payload names the
// planner-specific reason, so callers can branch on the reason without
// parsing messages:
//
//   absl::StatusOr<InitialPlan> plan = planner.Plan(map, start, goal);
//   if (GetPlanError(plan.status()) == PlanError::kNoPath) ...
#ifndef BLINDSPOT_CORE_INITIAL_PLAN_ERROR_H_
#define BLINDSPOT_CORE_INITIAL_PLAN_ERROR_H_

#include <optional>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace blindspot::initial {

enum class PlanError {
  kInvalidRequest,   // non-finite start or goal (InvalidArgument)
  kStartInObstacle,  // start cell occupied (FailedPrecondition)
  kStartOutsideMap,  // start outside the window or map bounds (OutOfRange)
  kGoalUnreachable,  // no free cell on the line to the goal (NotFound)
  kNoPath,           // A* exhausted the search volume (NotFound)
  kSearchLimit,      // A* hit max_expansions (ResourceExhausted)
  kOptimizerFailed,  // optimized spline still collides (Aborted)
  // Every trajectory from the start within the acceleration limit runs
  // into blocked cells (its velocity carries it there): found before any
  // search or optimization (Aborted).
  kStartCannotAvoid,
  kInfeasible,  // limits cannot be met by re-timing (OutOfRange)
};

const char* PlanErrorName(PlanError error);

// Whether `error` rejects the request itself or its start state (invalid
// input, a start outside the map, in an obstacle or unable to avoid one):
// found before the planner searches or optimizes, so it costs next to no
// compute.
bool IsStartRejection(PlanError error);

// A status with the canonical code listed above, `message`, and the
// reason as payload.
absl::Status MakePlanError(PlanError error, absl::string_view message);

// The reason carried by `status`, or nullopt for OK and foreign statuses.
std::optional<PlanError> GetPlanError(const absl::Status& status);

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_PLAN_ERROR_H_
