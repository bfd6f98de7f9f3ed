// blindspot-sim: flies a scenario's trials with one or all planner modes in
// the closed-loop simulator and prints a table like the paper's Table 1/6
// (docs/SCENARIOS.md is the contract for flags, report and outcomes).
//
//   build/bin/blindspot-sim --scenario=scenarios/partial/route_1.json
//       --planner=all --trials=3 --report=out.json --plot=out.svg
//
//   build/bin/blindspot-sim --scenario=scenarios/full/a.json
//       --server=127.0.0.1:50051 --report=out.json
//
// With --server every trial flies through that server (one vehicle per
// trial, created at its start and deleted at its end; client/sim_backend.h)
// and gives the same report as in-process, except the measured compute
// times. --tls_ca (and --tls_cert/--tls_key for mutual TLS,
// --tls_server_name) make that channel TLS.
//
// Exit status: 0 when the simulation ran (whatever the outcomes), 2 for a bad
// scenario file or flag (the message names the field), 1 for an internal
// failure or a server error (the message is the server's status).
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <tuple>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/sim/flight.h"
#include "core/sim/report.h"
#include "core/sim/scenario.h"
#include "core/sim/svg_plot.h"
#include "core/sim/world.h"
#if BLINDSPOT_HAVE_SIM_REMOTE
#include "client/client.h"
#include "client/sim_backend.h"
#endif

ABSL_FLAG(std::string, scenario, "", "scenario file (JSON), required");
ABSL_FLAG(std::string, planner, "framework",
          "framework, optimistic, conservative, a comma-separated list, or "
          "all (the three side by side)");
ABSL_FLAG(int, trials, 0, "number of trials (0: the scenario's)");
ABSL_FLAG(int, seed, -1, "seed of trial 0 (-1: the scenario's)");
ABSL_FLAG(std::string, server, "",
          "HOST:PORT of a blindspot server to fly every trial through (empty: "
          "the in-process planner)");
ABSL_FLAG(std::string, tls_ca, "",
          "with --server: TLS, PEM CA certificates that verify the server");
ABSL_FLAG(std::string, tls_cert, "",
          "with --server: mutual TLS, the client's PEM certificate chain");
ABSL_FLAG(std::string, tls_key, "",
          "with --server: mutual TLS, the client's PEM private key");
ABSL_FLAG(std::string, tls_server_name, "",
          "with --server and TLS: the name the server's certificate must "
          "carry (default: the host of --server)");
ABSL_FLAG(std::string, report, "",
          "write the JSON report here; with several planners one file per "
          "planner, NAME.PLANNER.json");
ABSL_FLAG(std::string, plot, "",
          "write an SVG plot of one trial here (several planners: overlaid)");
ABSL_FLAG(int, plot_trial, 0, "which trial the plot shows (0-based)");
ABSL_FLAG(double, replan_rate_hz, 30.0, "planner cycles per simulated second");
ABSL_FLAG(double, safety_margin_m, 0.1,
          "added to the vehicle radius for the planner's inflation, metres");
ABSL_FLAG(std::string, initial_planner, "guided",
          "the initial planner under framework and optimistic: guided "
          "(blindspot's A*-guided planner, the default) or ego (EGO-Planner "
          "as released); conservative always plans with guided");
ABSL_FLAG(bool, ideal, false,
          "fly the IDEAL loop (no sensing or planning delay, the vehicle "
          "exactly on its reference) whatever the scenario's `loop` says");
ABSL_FLAG(bool, known_world, false,
          "seed the planner's map with the world's truth before each trial: "
          "nothing is hidden, the bound of what foresight of the occluded "
          "space could give (in-process only, not with --server)");
ABSL_FLAG(std::string, plan_latency, "fixed",
          "fixed: each plan takes effect the scenario's plan_latency_s after "
          "it was asked for (repeatable); measured: after the cycle's "
          "measured compute time, at least plan_latency_s (not repeatable)");
ABSL_FLAG(bool, progress, true, "print one line per trial on stderr");
ABSL_FLAG(bool, verbose, false,
          "also print each trial's last planner decisions on stderr");
ABSL_FLAG(double, max_speed, 0.0,
          "fly with this speed limit, m/s per axis, instead of the "
          "scenario's limits.max_speed (0: the scenario's)");
ABSL_FLAG(std::string, partial_weights, "",
          "candidate score weights under PARTIAL rules, \"w_t,w_g,w_s\" "
          "(eq. 11; empty: the defaults 0.5,1.0,0.5)");
ABSL_FLAG(std::string, full_weights, "",
          "candidate score weights under FULL rules, \"w_t,w_e,w_s\" "
          "(eq. 14; empty: the defaults 1.0,0.5,0.5)");
ABSL_FLAG(std::string, depth_integration, "",
          "how the map fuses depth images: raycast or projective (empty: the "
          "map's default, projective)");
ABSL_FLAG(int, decisions, 12,
          "with --verbose: how many of the last decisions to print (at most "
          "the session's 1000)");

namespace {

using blindspot::sim::FlightOptions;
using blindspot::sim::TrialResult;
namespace session = blindspot::session;
namespace map = blindspot::map;

// "a,b,c" as three finite weights >= 0; the error names the flag.
absl::StatusOr<std::array<double, 3>> ParseWeights(const std::string& text,
                                                   const char* flag) {
  std::vector<std::string> parts = absl::StrSplit(text, ',');
  std::array<double, 3> w{};
  bool ok = parts.size() == 3;
  for (size_t i = 0; ok && i < 3; ++i) {
    ok = absl::SimpleAtod(parts[i], &w[i]) && std::isfinite(w[i]) && w[i] >= 0;
  }
  if (!ok) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--", flag, " must be three weights >= 0, \"a,b,c\"; got \"", text,
        "\""));
  }
  return w;
}

int Fail(int code, const std::string& message) {
  std::fprintf(stderr, "blindspot-sim: %s\n", message.c_str());
  return code;
}

std::string ReportPath(const std::string& base, const std::string& planner,
                       bool several) {
  if (!several) return base;
  std::filesystem::path p(base);
  const std::string ext = p.has_extension() ? p.extension().string() : ".json";
  p.replace_extension();
  return p.string() + "." + planner + ext;
}

bool WriteFile(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
  return static_cast<bool>(out);
}

int Run() {
  const std::string path = absl::GetFlag(FLAGS_scenario);
  if (path.empty()) return Fail(2, "--scenario is required");
  const std::string server = absl::GetFlag(FLAGS_server);
  if (!server.empty() && absl::GetFlag(FLAGS_known_world)) {
    return Fail(2,
                "--known_world seeds the in-process planner's map; it does "
                "not apply with --server");
  }
#if BLINDSPOT_HAVE_SIM_REMOTE
  std::unique_ptr<blindspot::Client> client;
  if (server.empty() && (!absl::GetFlag(FLAGS_tls_ca).empty() ||
                         !absl::GetFlag(FLAGS_tls_cert).empty() ||
                         !absl::GetFlag(FLAGS_tls_key).empty() ||
                         !absl::GetFlag(FLAGS_tls_server_name).empty())) {
    return Fail(2,
                "--tls_ca/--tls_cert/--tls_key/--tls_server_name apply "
                "only with --server");
  }
  if (!server.empty()) {
    blindspot::ClientOptions client_options;
    client_options.target = server;
    blindspot::TlsFiles tls;
    tls.ca_file = absl::GetFlag(FLAGS_tls_ca);
    tls.cert_file = absl::GetFlag(FLAGS_tls_cert);
    tls.key_file = absl::GetFlag(FLAGS_tls_key);
    tls.server_name_override = absl::GetFlag(FLAGS_tls_server_name);
    if (!tls.ca_file.empty() || !tls.cert_file.empty() ||
        !tls.key_file.empty()) {
      if (absl::Status s = blindspot::ConfigureTls(tls, &client_options);
          !s.ok()) {
        return Fail(2, "--tls_*: " + s.ToString());
      }
    }
    auto connected = blindspot::Client::Connect(client_options);
    if (!connected.ok()) {
      return Fail(2, "--server: " + connected.status().ToString());
    }
    client = *std::move(connected);
  }
#else
  if (!server.empty()) {
    return Fail(2,
                "--server: this blindspot-sim was built without the gRPC "
                "client (blindspot_sim_remote); run without --server");
  }
#endif
  auto scenario = blindspot::sim::LoadScenarioFile(path);
  if (!scenario.ok()) return Fail(2, std::string(scenario.status().message()));
  if (absl::GetFlag(FLAGS_trials) < 0) return Fail(2, "--trials must be >= 0");
  if (absl::GetFlag(FLAGS_trials) > 0)
    scenario->set_trials(absl::GetFlag(FLAGS_trials));
  if (absl::GetFlag(FLAGS_seed) >= 0)
    scenario->set_seed(absl::GetFlag(FLAGS_seed));
  if (const double v = absl::GetFlag(FLAGS_max_speed); v != 0.0) {
    if (!(std::isfinite(v) && v > 0.0)) {
      return Fail(2, absl::StrCat("--max_speed must be > 0 m/s, got ", v));
    }
    scenario->mutable_limits()->set_max_speed(v);
  }

  std::vector<session::PlannerMode> modes;
  const std::string planners = absl::GetFlag(FLAGS_planner);
  if (planners == "all") {
    modes = {session::PlannerMode::kFramework,
             session::PlannerMode::kOptimistic,
             session::PlannerMode::kConservative};
  } else {
    for (absl::string_view name : absl::StrSplit(planners, ',')) {
      auto mode = session::ParsePlannerMode(std::string(name));
      if (!mode.ok())
        return Fail(2, "--planner: " + std::string(mode.status().message()));
      modes.push_back(*mode);
    }
  }
  const int plot_trial = absl::GetFlag(FLAGS_plot_trial);
  if (plot_trial < 0 || plot_trial >= scenario->trials()) {
    return Fail(2, "--plot_trial must be in [0, trials)");
  }

  const std::string dir = std::filesystem::path(path).parent_path().string();
  auto world =
      blindspot::sim::World::FromScenario(*scenario, dir.empty() ? "." : dir);
  if (!world.ok()) return Fail(2, std::string(world.status().message()));

  FlightOptions options;
  options.replan_rate_hz = absl::GetFlag(FLAGS_replan_rate_hz);
  options.safety_margin_m = absl::GetFlag(FLAGS_safety_margin_m);
  options.ideal_loop = absl::GetFlag(FLAGS_ideal);
  options.known_world = absl::GetFlag(FLAGS_known_world);
  options.last_decisions = absl::GetFlag(FLAGS_decisions);
  if (const std::string d = absl::GetFlag(FLAGS_depth_integration);
      !d.empty()) {
    options.depth_integration = map::ParseDepthIntegration(d);
    if (!options.depth_integration) {
      return Fail(2, absl::StrCat("--depth_integration must be raycast or "
                                  "projective, got '",
                                  d, "'"));
    }
  }
  for (auto [flag, text, out] :
       {std::tuple{"partial_weights", absl::GetFlag(FLAGS_partial_weights),
                   &options.partial_weights},
        std::tuple{"full_weights", absl::GetFlag(FLAGS_full_weights),
                   &options.full_weights}}) {
    if (text.empty()) continue;
    absl::StatusOr<std::array<double, 3>> w = ParseWeights(text, flag);
    if (!w.ok()) return Fail(2, std::string(w.status().message()));
    *out = *w;
  }
  if (options.last_decisions < 0) {
    return Fail(2, absl::StrCat("--decisions must be >= 0, got ",
                                options.last_decisions));
  }
  {
    auto kind =
        session::ParseInitialPlannerKind(absl::GetFlag(FLAGS_initial_planner));
    if (!kind.ok()) {
      return Fail(2,
                  "--initial_planner: " + std::string(kind.status().message()));
    }
    options.initial_planner = *kind;
  }
  if (const std::string latency = absl::GetFlag(FLAGS_plan_latency);
      latency == "measured") {
    options.measured_plan_latency = true;
  } else if (latency != "fixed") {
    return Fail(
        2, "--plan_latency must be fixed or measured, got \"" + latency + "\"");
  }
  const bool progress = absl::GetFlag(FLAGS_progress);

  std::vector<blindspot::sim::v1::Report> reports;
  std::vector<TrialResult> plotted;  // trial plot_trial of each mode
  for (session::PlannerMode mode : modes) {
    options.mode = mode;
    options.record_trace = !absl::GetFlag(FLAGS_plot).empty();
    std::vector<blindspot::sim::TrialMetrics> metrics;
    for (int k = 0; k < scenario->trials(); ++k) {
      const int seed = scenario->seed() + k;
      options.record_trace =
          !absl::GetFlag(FLAGS_plot).empty() && k == plot_trial;
      absl::StatusOr<TrialResult> trial;
#if BLINDSPOT_HAVE_SIM_REMOTE
      if (client != nullptr) {
        blindspot::sim::RemoteBackend remote(
            *client,
            blindspot::sim::SimVehicleId(scenario->name(), mode, seed));
        trial =
            blindspot::sim::FlyTrial(*scenario, *world, options, seed, remote);
      } else {
        trial = blindspot::sim::FlyTrial(*scenario, *world, options, seed);
      }
#else
      trial = blindspot::sim::FlyTrial(*scenario, *world, options, seed);
#endif
      if (!trial.ok()) {
        return Fail(1, std::string(session::PlannerModeName(mode)) + " trial " +
                           std::to_string(k) + ": " +
                           trial.status().ToString());
      }
      const auto& t = trial->metrics;
      if (progress) {
        std::fprintf(stderr,
                     "[%s] trial %d/%d seed %d: %s in %.2f s, %.2f m, %d "
                     "replans, %d switches, occlusions P/F %d/%d (%s)\n",
                     session::PlannerModeName(mode), k + 1, scenario->trials(),
                     seed, blindspot::sim::OutcomeName(t.outcome),
                     t.flight_time_s, t.trajectory_length_m, t.replans,
                     t.switches, t.partial_occlusions, t.full_occlusions,
                     t.detail.c_str());
      }
      if (absl::GetFlag(FLAGS_verbose)) {
        for (const std::string& line : trial->last_decisions) {
          std::fprintf(stderr, "    %s\n", line.c_str());
        }
      }
      metrics.push_back(t);
      if (k == plot_trial) plotted.push_back(*std::move(trial));
    }
    reports.push_back(blindspot::sim::BuildReport(
        scenario->name(), session::PlannerModeName(mode), metrics));
    *reports.back().mutable_loop() =
        blindspot::sim::LoopSettingsFor(*scenario, options);
    {
      const session::SessionConfig flown =
          blindspot::sim::SessionConfigFor(*scenario, options);
      blindspot::sim::v1::Report& r = reports.back();
      r.set_max_speed_mps(flown.planner.max_speed_mps);
      r.set_depth_integration(
          map::DepthIntegrationName(flown.map.depth_integration));
      auto* w = r.mutable_weights();
      w->set_partial_w_t(flown.occlusion.partial_w_t);
      w->set_partial_w_g(flown.occlusion.partial_w_g);
      w->set_partial_w_s(flown.occlusion.partial_w_s);
      w->set_full_w_t(flown.occlusion.full_w_t);
      w->set_full_w_e(flown.occlusion.full_w_e);
      w->set_full_w_s(flown.occlusion.full_w_s);
    }
    reports.back().set_initial_planner(session::InitialPlannerKindName(
        mode == session::PlannerMode::kConservative
            ? session::InitialPlannerKind::kGuided
            : options.initial_planner));
  }

  std::printf("%s",
              blindspot::sim::FormatTable(scenario->name(), reports).c_str());
  if (const std::string base = absl::GetFlag(FLAGS_report); !base.empty()) {
    for (const auto& r : reports) {
      auto json = blindspot::sim::ReportToJson(r);
      if (!json.ok()) return Fail(1, std::string(json.status().message()));
      const std::string out = ReportPath(base, r.planner(), reports.size() > 1);
      if (!WriteFile(out, *json)) return Fail(1, "cannot write " + out);
      std::printf("report     %s\n", out.c_str());
    }
  }
  if (const std::string out = absl::GetFlag(FLAGS_plot); !out.empty()) {
    std::vector<blindspot::sim::PlotRun> runs;
    for (size_t i = 0; i < plotted.size(); ++i) {
      runs.push_back({session::PlannerModeName(modes[i]), &plotted[i]});
    }
    if (!WriteFile(out, blindspot::sim::RenderSvg(*world, *scenario, runs))) {
      return Fail(1, "cannot write " + out);
    }
    std::printf("plot       %s\n", out.c_str());
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "Flies a scenario in the closed-loop simulator.\nUsage: blindspot-sim "
      "--scenario=FILE --planner=framework|optimistic|conservative|all "
      "[--trials=N] [--seed=S] [--server=HOST:PORT [--tls_ca=CA.pem "
      "[--tls_cert=C.pem --tls_key=C.key]]] [--report=out.json] "
      "[--plot=out.svg]");
  absl::ParseCommandLine(argc, argv);
  return Run();
}
