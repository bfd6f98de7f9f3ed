// The load generator's report: JSON for other tools (--report=FILE) and a
// table for people. Other tools read the JSON: the names below are fixed
// (add fields freely, never rename these):
//
//   {"rpcs": {"Step": {"calls": 5000, "errors": {"DEADLINE_EXCEEDED": 2},
//                      "rate_hz": 500.0, "p50_ms": .., "p90_ms": ..,
//                      "p99_ms": .., "p999_ms": .., "max_ms": ..}, ...},
//    "vehicles": 50, "capacity_vehicles": 40}
//
// capacity_vehicles only with --ramp. Each RPC also has ok, min_ms,
// mean_ms and, when the server returned ComputeTiming, compute_ms_mean,
// queue_ms_mean, their p50 / p99 / max (compute_ms_p99, queue_ms_p99,
// ...), server_share (the mean compute + queue over the mean latency) and
// stages_ms_mean; a state RPC (Step, PlanInitial, ClassifyOcclusion,
// GetBestCandidate) also with_frame and without_frame {calls, p50_ms, ...,
// max_ms}: its latency split into the calls due at the same instant as a
// frame of their vehicle (which the server applies first, so they wait
// for that update) and the others; with GetServerStats, server_calls and
// server_latency_mean_ms (the server's own count and mean over the run).
// Top level also: open_loop, duration_s, elapsed_s, sent, incomplete,
// send_lag_ms, target, scenario, flights, setup_calls, server_stats,
// server_vehicles and, with --ramp, ramp {rpc, p99_bound_ms, levels}.
// Percentiles are nearest-rank order statistics of every call
// (latency_stats.h), in milliseconds.
//
// Usage:
//   std::string json = ReportToJson(*report);
//   std::fputs(ReportTable(*report).c_str(), stdout);
//
// Thread safety: pure functions.
#ifndef BLINDSPOT_CLIENT_LOAD_LOAD_REPORT_H_
#define BLINDSPOT_CLIENT_LOAD_LOAD_REPORT_H_

#include <string>

#include "client/load/load_generator.h"

namespace blindspot::load {

// Pretty-printed JSON, ending with a newline. Non-finite numbers are null.
std::string ReportToJson(const LoadReport& report);

// A fixed-width table per RPC of the reported level, the errors by code,
// the server's figures and, with ramp, one line per level.
std::string ReportTable(const LoadReport& report);

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_LOAD_REPORT_H_
