// Reports of simulated trials (docs/SCENARIOS.md, "The report"): the JSON
// contract, and the human table in the paper's Table 1/6 columns.
#ifndef BLINDSPOT_CORE_SIM_REPORT_H_
#define BLINDSPOT_CORE_SIM_REPORT_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "blindspot/sim/v1/scenario.pb.h"
#include "core/sim/trial.h"

namespace blindspot::sim {

// Mean and sample standard deviation (n - 1; 0 below two values) of xs;
// {0, 0} when empty.
std::pair<double, double> MeanAndSampleStd(const std::vector<double>& xs);

// The report of one planner on one scenario. Lengths and flight times are
// averaged over successful trials, replanning times over all replans of all
// trials; standard deviations are sample deviations (0 below two values).
v1::Report BuildReport(const std::string& scenario_name,
                       const std::string& planner,
                       const std::vector<TrialMetrics>& trials);

// JSON with the contract's snake_case names, every field printed.
absl::StatusOr<std::string> ReportToJson(const v1::Report& report);

// A fixed-width table, one row per report:
// planner, successes/trials, ATL, STL, AFT, SFT, ART, SRT and event counts.
std::string FormatTable(const std::string& scenario_name,
                        const std::vector<v1::Report>& reports);

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_REPORT_H_
