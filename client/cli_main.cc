// blindspot-cli: one call of the blindspot planning service per run, through
// the C++ client library (client/client.h). Run it without arguments for
// the usage text (kUsage below).
//
//   build/bin/blindspot-cli create uav1
//   build/bin/blindspot-cli import-cloud uav1 scan.xyz --origin=0,0,1
//   build/bin/blindspot-cli plan uav1 --from=0,0,1 --goal=5,0,1 --samples_s=0.5
//   build/bin/blindspot-cli --format=json get uav1
//
// Output: --format=text prints a short summary; --format=json prints the
// response message in protobuf JSON with the proto field names.
//
// Exit status: 0 on success; 1 when the call fails (stderr:
// "blindspot-cli: CODE: message") or the output file cannot be written; 2
// for a usage error (stderr names the argument, then the usage text) or an
// input file that cannot be read or parsed.
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/reflection.h"
#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "blindspot/v1/planner.pb.h"
#include "client/client.h"
#include "client/point_cloud_io.h"
#include "google/protobuf/struct.pb.h"
#include "google/protobuf/util/json_util.h"

namespace {

// A point or vector given as "x,y,z" on the command line.
struct Vec3Flag {
  double x = 0, y = 0, z = 0;
};

bool AbslParseFlag(absl::string_view text, Vec3Flag* out, std::string* error) {
  const std::vector<absl::string_view> parts = absl::StrSplit(text, ',');
  double v[3];
  if (parts.size() != 3) {
    *error = "expected x,y,z (three numbers separated by commas)";
    return false;
  }
  for (int i = 0; i < 3; ++i) {
    if (!absl::SimpleAtod(parts[i], &v[i]) || !std::isfinite(v[i])) {
      *error = absl::StrCat("\"", parts[i], "\" is not a finite number");
      return false;
    }
  }
  *out = {v[0], v[1], v[2]};
  return true;
}

std::string AbslUnparseFlag(const Vec3Flag& v) {
  return absl::StrCat(v.x, ",", v.y, ",", v.z);
}

}  // namespace

ABSL_FLAG(std::string, target, "127.0.0.1:50051",
          "HOST:PORT of the blindspot server");
ABSL_FLAG(std::string, format, "text", "output format: text or json");
ABSL_FLAG(double, deadline_s, 10.0, "deadline of the call, seconds");
ABSL_FLAG(std::string, config, "",
          "create: a blindspot.v1.VehicleConfig in protobuf JSON (a file)");
ABSL_FLAG(int, history, 0, "get: how many recent decisions to ask for");
ABSL_FLAG(std::optional<Vec3Flag>, origin, std::nullopt,
          "import-cloud, step: the sensor origin x,y,z, metres, world frame");
ABSL_FLAG(std::optional<double>, stamp_s, std::nullopt,
          "the vehicle's stamp of the call, seconds");
ABSL_FLAG(std::optional<Vec3Flag>, goal, std::nullopt,
          "plan: the goal x,y,z, metres");
ABSL_FLAG(std::optional<Vec3Flag>, from, std::nullopt,
          "plan: the start x,y,z, metres (at rest)");
ABSL_FLAG(std::optional<double>, samples_s, std::nullopt,
          "plan, best, step: also sample the trajectory at this interval, s");
ABSL_FLAG(std::optional<Vec3Flag>, at, std::nullopt,
          "classify, best, step: the vehicle's position x,y,z, metres");
ABSL_FLAG(std::optional<Vec3Flag>, velocity, std::nullopt,
          "classify, best, step: the vehicle's velocity, m/s (default 0)");
ABSL_FLAG(std::string, cloud, "",
          "step: a point cloud file (.ply or .xyz) fused first");
ABSL_FLAG(std::string, tls_ca, "",
          "TLS: PEM CA certificates that verify the server");
ABSL_FLAG(std::string, tls_cert, "",
          "mutual TLS: the client's PEM certificate chain (with --tls_key)");
ABSL_FLAG(std::string, tls_key, "",
          "mutual TLS: the client's PEM private key (with --tls_cert)");
ABSL_FLAG(std::string, tls_server_name, "",
          "TLS: the name the server's certificate must carry (default: the "
          "host of --target)");

namespace {

namespace v1 = blindspot::v1;

constexpr char kUsage[] =
    R"(usage: blindspot-cli [--target=HOST:PORT] [--format=text|json]
                     [--deadline_s=S] [--tls_ca=CA.pem [--tls_cert=C.pem
                     --tls_key=C.key] [--tls_server_name=NAME]]
                     COMMAND [ARGS] [FLAGS]

commands:
  create VEHICLE [--config=FILE.json]     CreateVehicle (VehicleConfig JSON)
  get VEHICLE [--history=N]               GetVehicle
  list                                    ListVehicles
  delete VEHICLE                          DeleteVehicle
  import-map VEHICLE FILE.bt              ImportMap (an OctoMap .bt file)
  import-cloud VEHICLE FILE.{ply,xyz} --origin=X,Y,Z [--stamp_s=S]
                                          UpdateMap with a point cloud
  plan VEHICLE --goal=X,Y,Z [--from=X,Y,Z] [--stamp_s=S] [--samples_s=DT]
                                          PlanInitial, at rest at --from
  classify VEHICLE --at=X,Y,Z --stamp_s=S [--velocity=VX,VY,VZ]
                                          ClassifyOcclusion
  best VEHICLE --at=X,Y,Z --stamp_s=S [--velocity=VX,VY,VZ] [--samples_s=DT]
                                          GetBestCandidate
  step VEHICLE --at=X,Y,Z --stamp_s=S [--velocity=VX,VY,VZ]
       [--cloud=FILE.{ply,xyz} --origin=X,Y,Z] [--samples_s=DT]
                                          Step (one planning cycle)
  export-map VEHICLE FILE.bt              ExportMap, written to FILE.bt
  health [SERVICE]                        grpc.health.v1 Check

defaults: --target=127.0.0.1:50051 --format=text --deadline_s=10;
  --from=0,0,0; --stamp_s of import-cloud and plan: the vehicle's last
  stamp (0 for a new vehicle); --velocity=0,0,0.
tls: any of --tls_ca, --tls_cert/--tls_key (a client certificate, for a
  server with mutual TLS) makes the channel TLS; without --tls_ca gRPC's
  default roots verify the server. None: plaintext.
output: --format=text a summary; --format=json the response message in
  protobuf JSON (proto field names); export-map and health print a small
  JSON object, delete {}.
exit status: 0 ok, 1 the call failed (CODE: message on stderr), 2 usage
  or input file error.
)";

constexpr const char* kGlobalFlags[] = {
    "target",   "format",  "deadline_s",     "tls_ca",
    "tls_cert", "tls_key", "tls_server_name"};
constexpr const char* kCommandFlags[] = {
    "config", "history",   "origin", "stamp_s",  "goal",
    "from",   "samples_s", "at",     "velocity", "cloud"};

// An error before any call: exit 2.
struct UsageError {
  std::string message;
  bool show_usage = true;
};

int ReportUsageError(const UsageError& error) {
  std::fprintf(stderr, "blindspot-cli: %s\n", error.message.c_str());
  if (error.show_usage) std::fprintf(stderr, "\n%s", kUsage);
  return 2;
}

int ReportStatus(const absl::Status& status) {
  std::fprintf(stderr, "blindspot-cli: %s: %s\n",
               absl::StatusCodeToString(status.code()).c_str(),
               std::string(status.message()).c_str());
  return 1;
}

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::NotFoundError(
        absl::StrCat(path, ": cannot open: ", std::strerror(errno)));
  }
  std::ostringstream bytes;
  bytes << in.rdbuf();
  if (in.bad()) return absl::DataLossError(absl::StrCat(path, ": read error"));
  return bytes.str();
}

absl::Status WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) {
    return absl::PermissionDeniedError(
        absl::StrCat(path, ": cannot write: ", std::strerror(errno)));
  }
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) {
    return absl::DataLossError(absl::StrCat(path, ": write error"));
  }
  return absl::OkStatus();
}

// ---------------------------------------------------------------- output

std::string Json(const google::protobuf::Message& message) {
  google::protobuf::util::JsonPrintOptions options;
  options.add_whitespace = true;
  options.always_print_primitive_fields = true;
  options.preserve_proto_field_names = true;
  std::string out;
  google::protobuf::util::Status status =
      google::protobuf::util::MessageToJsonString(message, &out, options);
  if (!status.ok())
    return absl::StrCat("{\"error\": \"", status.ToString(), "\"}\n");
  return out;
}

std::string Vec(const v1::Vec3& v) {
  return absl::StrFormat("(%.3f, %.3f, %.3f)", v.x(), v.y(), v.z());
}

// An enum value's name without its type prefix: "PARTIAL" for
// OCCLUSION_CLASS_PARTIAL.
std::string Short(const std::string& name, absl::string_view prefix) {
  return absl::StartsWith(name, prefix) ? name.substr(prefix.size()) : name;
}

std::string OcclusionName(v1::OcclusionClass c) {
  return Short(v1::OcclusionClass_Name(c), "OCCLUSION_CLASS_");
}

void PrintTrajectory(const v1::Trajectory& t) {
  int bsplines = 0, polynomials = 0;
  for (const v1::TrajectorySegment& s : t.segments()) {
    if (s.has_bspline()) ++bsplines;
    if (s.has_polynomial()) ++polynomials;
  }
  absl::PrintF(
      "trajectory %d: start stamp %.3f s, duration %.3f s, %d segment%s (%d "
      "B-spline, %d polynomial)\n",
      t.trajectory_id(), t.start_stamp_s(), t.duration_s(), t.segments_size(),
      t.segments_size() == 1 ? "" : "s", bsplines, polynomials);
  if (t.samples_size() == 0) return;
  absl::PrintF("%9s %9s %9s %9s %9s\n", "t_s", "x_m", "y_m", "z_m",
               "speed_mps");
  for (const v1::TrajectorySample& s : t.samples()) {
    const v1::Vec3& v = s.velocity_mps();
    absl::PrintF("%9.3f %9.3f %9.3f %9.3f %9.3f\n", s.t_s(), s.position_m().x(),
                 s.position_m().y(), s.position_m().z(),
                 std::sqrt(v.x() * v.x() + v.y() * v.y() + v.z() * v.z()));
  }
}

void PrintPlanInfo(const v1::PlanInfo& p) {
  absl::PrintF("local goal %s%s%s\n", Vec(p.local_goal_m()),
               p.reached_final_goal() ? " (the requested goal)"
                                      : " (short of the requested goal)",
               p.local_goal_moved() ? ", moved" : "");
  absl::PrintF(
      "guide path %d points, A* expansions %d, optimizer iterations %d, "
      "rebound rounds %d, time reallocations %d, slow seeds %d, unoptimized "
      "fallbacks %d\n",
      p.guide_path_m_size(), p.astar_expansions(), p.optimizer_iterations(),
      p.rebound_rounds(), p.time_reallocations(), p.slow_seeds(),
      p.unoptimized_fallbacks());
}

void PrintTiming(const v1::ComputeTiming& t) {
  absl::PrintF("compute %.2f ms (queue %.2f ms)\n", t.compute_ms(),
               t.queue_ms());
}

void PrintVehicleLine(const v1::Vehicle& v) {
  const v1::VehicleStatus& s = v.status();
  absl::PrintF(
      "%-24s %-12s %-10s %8d %s\n", v.vehicle_id(),
      Short(v1::PlannerMode_Name(v.config().mode()), "PLANNER_MODE_"),
      s.has_trajectory() ? absl::StrCat(s.trajectory_id()) : "-",
      s.map_revision(),
      s.has_last_stamp_s() ? absl::StrFormat("%.3f", s.last_stamp_s()) : "-");
}

void PrintVehicle(const v1::Vehicle& v) {
  const v1::VehicleConfig& c = v.config();
  const v1::VehicleStatus& s = v.status();
  absl::PrintF(
      "vehicle %s: mode %s, initial planner %s, resolution %.3f m, window "
      "%.1f x %.1f x %.1f m, inflation %.2f m\n",
      v.vehicle_id(), Short(v1::PlannerMode_Name(c.mode()), "PLANNER_MODE_"),
      Short(v1::InitialPlannerKind_Name(c.initial_planner()),
            "INITIAL_PLANNER_"),
      c.map().resolution_m(), c.map().window_size_m().x(),
      c.map().window_size_m().y(), c.map().window_size_m().z(),
      c.map().inflation_radius_m());
  const v1::Box& b = c.map().bounds_m();
  const bool bounded =
      std::isfinite(b.min_m().x()) || std::isfinite(b.min_m().y()) ||
      std::isfinite(b.min_m().z()) || std::isfinite(b.max_m().x()) ||
      std::isfinite(b.max_m().y()) || std::isfinite(b.max_m().z());
  if (c.map().has_bounds_m() && bounded) {
    absl::PrintF("bounds %s to %s\n", Vec(c.map().bounds_m().min_m()),
                 Vec(c.map().bounds_m().max_m()));
  }
  absl::PrintF("trajectory %s, goal %s, last stamp %s, map revision %d%s%s\n",
               s.has_trajectory() ? absl::StrCat(s.trajectory_id()) : "none",
               s.has_goal_m() ? Vec(s.goal_m()) : "none",
               s.has_last_stamp_s()
                   ? absl::StrFormat("%.3f s", s.last_stamp_s())
                   : "none",
               s.map_revision(), s.candidates_live() ? ", candidates live" : "",
               s.goal_reached() ? ", goal reached" : "");
  const v1::SessionCounters& n = s.counters();
  absl::PrintF(
      "counters: plans %d, replans %d (failed %d), emergency stops %d, "
      "partial %d, full %d, cannot stop %d, switches %d, discards %d, no "
      "candidate %d\n",
      n.plans(), n.replans(), n.replan_failures(), n.emergency_stops(),
      n.partial_occlusions(), n.full_occlusions(),
      n.cannot_stop_before_unknown(), n.switches(), n.discards(),
      n.no_candidate_fallbacks());
}

void PrintMapUpdate(const v1::MapUpdate& u) {
  const v1::InsertStats& s = u.stats();
  absl::PrintF(
      "%d points in: %d rays, %d occupied / %d free updates, %d outside "
      "bounds, %d no return; map revision %d\n",
      s.points_in(), s.rays(), s.occupied_updates(), s.free_updates(),
      s.outside_bounds(), s.no_return(), u.map_revision());
  if (u.has_active_collision_stamp_s()) {
    absl::PrintF("active trajectory collides at stamp %.3f s\n",
                 u.active_collision_stamp_s());
  }
  if (u.candidates_rescored() > 0) {
    absl::PrintF("%d candidates rescored\n", u.candidates_rescored());
  }
}

void PrintOcclusion(const v1::OcclusionResult& o) {
  absl::PrintF("occlusion %s (%s) at t %.3f s, %s\n",
               OcclusionName(o.occlusion_class()),
               Short(v1::DetectionReason_Name(o.reason()), "DETECTION_REASON_"),
               o.t_cur_s(), Vec(o.p_cur_m()));
  if (o.has_t_unk_s()) {
    absl::PrintF("first unknown at t %.3f s, %s\n", o.t_unk_s(),
                 Vec(o.p_unk_m()));
  }
  if (o.has_t_c_s()) {
    absl::PrintF(
        "critical time t_c %.3f s, t_e %.3f s%s\n", o.t_c_s(), o.t_e_s(),
        o.cannot_stop_before_unknown() ? ", cannot stop before the unknown"
                                       : "");
  }
}

void PrintCandidates(const v1::CandidateSet& set) {
  int survivors = 0;
  for (const v1::Candidate& c : set.candidates()) {
    if (c.state() != v1::CANDIDATE_STATE_DROPPED) ++survivors;
  }
  absl::PrintF("candidates: %d (%d not dropped) for %s, rules %s, best %d\n",
               set.candidates_size(), survivors,
               OcclusionName(set.created_for()), OcclusionName(set.rules()),
               set.best_index());
}

void PrintDecision(const v1::SwitchDecision& d) {
  std::string line = absl::StrCat(
      "decision ", Short(v1::SwitchKind_Name(d.kind()), "SWITCH_KIND_"));
  if (d.kind() == v1::SWITCH_KIND_SWITCH) {
    absl::StrAppend(&line, " to candidate ", d.candidate_index(),
                    d.secondary() ? " (secondary)" : "");
  }
  if (d.has_collision_time_s()) {
    absl::StrAppend(&line, absl::StrFormat(", collision at t %.3f s",
                                           d.collision_time_s()));
  }
  if (d.rejected_size() > 0) {
    absl::StrAppend(&line, ", ", d.rejected_size(), " rejected");
  }
  if (d.untried_candidates() > 0) {
    absl::StrAppend(&line, ", ", d.untried_candidates(), " untried");
  }
  if (d.replanned()) absl::StrAppend(&line, ", replanned");
  absl::PrintF("%s\n", line);
}

// One line of a vehicle's decision log.
void PrintDecisionRecord(const v1::Decision& d) {
  absl::PrintF("at %.3f s: %s %s\n", d.stamp_s(),
               Short(v1::DecisionKind_Name(d.kind()), "DECISION_KIND_"),
               d.detail());
}

// ------------------------------------------------------------- commands

struct Invocation {
  std::vector<std::string> args;  // after the command
  bool json = false;
  blindspot::Client* client = nullptr;
  blindspot::CallOptions call;
};

using Handler = std::function<int(Invocation&)>;

struct Command {
  const char* name;
  std::vector<const char*> args;           // positional, required
  std::vector<const char*> optional_args;  // positional, optional
  std::vector<const char*> flags;          // allowed command flags
  std::vector<const char*> required;       // required command flags
  Handler run;
};

v1::Vec3 ToVec3(const Vec3Flag& v) {
  v1::Vec3 out;
  out.set_x(v.x);
  out.set_y(v.y);
  out.set_z(v.z);
  return out;
}

// The state at --at with --velocity (default 0) at --stamp_s.
v1::VehicleState StateFromFlags() {
  v1::VehicleState state;
  *state.mutable_position_m() = ToVec3(*absl::GetFlag(FLAGS_at));
  *state.mutable_velocity_mps() =
      ToVec3(absl::GetFlag(FLAGS_velocity).value_or(Vec3Flag{}));
  state.set_stamp_s(*absl::GetFlag(FLAGS_stamp_s));
  return state;
}

// --stamp_s, else the vehicle's last stamp, else 0.
absl::StatusOr<double> StampOrLast(Invocation& inv, const std::string& id) {
  if (absl::GetFlag(FLAGS_stamp_s).has_value()) {
    return *absl::GetFlag(FLAGS_stamp_s);
  }
  v1::GetVehicleRequest request;
  request.set_vehicle_id(id);
  absl::StatusOr<v1::Vehicle> vehicle =
      inv.client->GetVehicle(request, inv.call);
  if (!vehicle.ok()) return vehicle.status();
  return vehicle->status().has_last_stamp_s() ? vehicle->status().last_stamp_s()
                                              : 0.0;
}

// Sample interval from --samples_s (0 when not given).
double SampleInterval() { return absl::GetFlag(FLAGS_samples_s).value_or(0.0); }

int RunCreate(Invocation& inv) {
  v1::CreateVehicleRequest request;
  request.set_vehicle_id(inv.args[0]);
  const std::string config_path = absl::GetFlag(FLAGS_config);
  if (!config_path.empty()) {
    absl::StatusOr<std::string> text = ReadFile(config_path);
    if (!text.ok()) {
      return ReportUsageError(
          {absl::StrCat("--config=", text.status().message()), false});
    }
    google::protobuf::util::JsonParseOptions options;
    options.ignore_unknown_fields = false;
    google::protobuf::util::Status parsed =
        google::protobuf::util::JsonStringToMessage(
            *text, request.mutable_config(), options);
    if (!parsed.ok()) {
      return ReportUsageError(
          {absl::StrCat("--config=", config_path,
                        ": not a blindspot.v1.VehicleConfig: ",
                        parsed.message().ToString()),
           false});
    }
  }
  absl::StatusOr<v1::CreateVehicleResponse> r =
      inv.client->CreateVehicle(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  absl::PrintF("%s vehicle %s\n",
               r->created() ? "created" : "already existed with this config:",
               r->vehicle().vehicle_id());
  PrintVehicle(r->vehicle());
  return 0;
}

int RunGet(Invocation& inv) {
  v1::GetVehicleRequest request;
  request.set_vehicle_id(inv.args[0]);
  request.set_history_limit(absl::GetFlag(FLAGS_history));
  absl::StatusOr<v1::Vehicle> r = inv.client->GetVehicle(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  PrintVehicle(*r);
  for (const v1::Decision& d : r->history()) PrintDecisionRecord(d);
  return 0;
}

int RunList(Invocation& inv) {
  absl::StatusOr<v1::ListVehiclesResponse> r =
      inv.client->ListVehicles(inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  if (r->vehicles_size() == 0) {
    absl::PrintF("no vehicles\n");
    return 0;
  }
  absl::PrintF("%-24s %-12s %-10s %8s %s\n", "VEHICLE", "MODE", "TRAJECTORY",
               "MAP_REV", "LAST_STAMP_S");
  for (const v1::Vehicle& v : r->vehicles()) PrintVehicleLine(v);
  return 0;
}

int RunDelete(Invocation& inv) {
  absl::Status s = inv.client->DeleteVehicle(inv.args[0], inv.call);
  if (!s.ok()) return ReportStatus(s);
  if (inv.json) {
    absl::PrintF("%s", Json(v1::DeleteVehicleResponse()));
  } else {
    absl::PrintF("deleted vehicle %s\n", inv.args[0]);
  }
  return 0;
}

int RunImportMap(Invocation& inv) {
  absl::StatusOr<std::string> bytes = ReadFile(inv.args[1]);
  if (!bytes.ok()) {
    return ReportUsageError({std::string(bytes.status().message()), false});
  }
  absl::StatusOr<v1::ImportMapResponse> r =
      inv.client->ImportMap(inv.args[0], *bytes, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
  } else {
    absl::PrintF(
        "imported %s (%d bytes) into %s: map revision %d, %d occupied "
        "cells\n",
        inv.args[1], r->bytes_received(), inv.args[0], r->map_revision(),
        r->occupied_cells());
  }
  return 0;
}

// Reads a point cloud file into `cloud` with the --origin.
std::optional<UsageError> LoadCloud(const std::string& path,
                                    v1::PointCloud* cloud) {
  absl::StatusOr<std::vector<float>> points =
      blindspot::ReadPointCloudFile(path);
  if (!points.ok()) {
    return UsageError{std::string(points.status().message()), false};
  }
  if (points->empty()) {
    return UsageError{absl::StrCat(path, ": no points"), false};
  }
  cloud->mutable_points_xyz_m()->Add(points->begin(), points->end());
  *cloud->mutable_sensor_origin_m() = ToVec3(*absl::GetFlag(FLAGS_origin));
  return std::nullopt;
}

int RunImportCloud(Invocation& inv) {
  v1::UpdateMapRequest request;
  request.set_vehicle_id(inv.args[0]);
  if (std::optional<UsageError> e =
          LoadCloud(inv.args[1], request.mutable_point_cloud());
      e.has_value()) {
    return ReportUsageError(*e);
  }
  absl::StatusOr<double> stamp = StampOrLast(inv, inv.args[0]);
  if (!stamp.ok()) return ReportStatus(stamp.status());
  request.set_stamp_s(*stamp);
  absl::StatusOr<v1::UpdateMapResponse> r =
      inv.client->UpdateMap(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  absl::PrintF("fused %s into %s at stamp %.3f s\n", inv.args[1], inv.args[0],
               *stamp);
  PrintMapUpdate(r->update());
  PrintTiming(r->timing());
  return 0;
}

int RunPlan(Invocation& inv) {
  v1::PlanInitialRequest request;
  request.set_vehicle_id(inv.args[0]);
  absl::StatusOr<double> stamp = StampOrLast(inv, inv.args[0]);
  if (!stamp.ok()) return ReportStatus(stamp.status());
  v1::VehicleState* state = request.mutable_state();
  *state->mutable_position_m() =
      ToVec3(absl::GetFlag(FLAGS_from).value_or(Vec3Flag{}));
  *state->mutable_velocity_mps() = v1::Vec3();
  *state->mutable_acceleration_mps2() = v1::Vec3();
  state->set_stamp_s(*stamp);
  *request.mutable_goal_m() = ToVec3(*absl::GetFlag(FLAGS_goal));
  request.set_sample_interval_s(SampleInterval());
  absl::StatusOr<v1::PlanInitialResponse> r =
      inv.client->PlanInitial(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  PrintTrajectory(r->trajectory());
  PrintPlanInfo(r->plan());
  PrintTiming(r->timing());
  return 0;
}

int RunClassify(Invocation& inv) {
  v1::ClassifyOcclusionRequest request;
  request.set_vehicle_id(inv.args[0]);
  *request.mutable_state() = StateFromFlags();
  absl::StatusOr<v1::ClassifyOcclusionResponse> r =
      inv.client->ClassifyOcclusion(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  PrintOcclusion(r->occlusion());
  if (r->candidates_created()) {
    PrintCandidates(r->candidates());
  } else {
    absl::PrintF("no candidates created%s\n",
                 r->note().empty() ? "" : absl::StrCat(": ", r->note()));
  }
  PrintTiming(r->timing());
  return 0;
}

int RunBest(Invocation& inv) {
  v1::GetBestCandidateRequest request;
  request.set_vehicle_id(inv.args[0]);
  *request.mutable_state() = StateFromFlags();
  request.set_sample_interval_s(SampleInterval());
  absl::StatusOr<v1::GetBestCandidateResponse> r =
      inv.client->GetBestCandidate(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  PrintDecision(r->decision());
  if (r->has_candidates()) PrintCandidates(r->candidates());
  PrintTrajectory(r->trajectory());
  PrintTiming(r->timing());
  return 0;
}

int RunStep(Invocation& inv) {
  v1::StepRequest request;
  request.set_vehicle_id(inv.args[0]);
  *request.mutable_state() = StateFromFlags();
  request.set_sample_interval_s(SampleInterval());
  const std::string cloud = absl::GetFlag(FLAGS_cloud);
  if (!cloud.empty()) {
    if (std::optional<UsageError> e =
            LoadCloud(cloud, request.mutable_point_cloud());
        e.has_value()) {
      return ReportUsageError(*e);
    }
  }
  absl::StatusOr<v1::StepResponse> r = inv.client->Step(request, inv.call);
  if (!r.ok()) return ReportStatus(r.status());
  if (inv.json) {
    absl::PrintF("%s", Json(*r));
    return 0;
  }
  if (r->has_map_update()) PrintMapUpdate(r->map_update());
  if (r->has_occlusion()) PrintOcclusion(r->occlusion());
  if (r->has_decision()) PrintDecision(r->decision());
  if (r->has_candidates()) PrintCandidates(r->candidates());
  for (const v1::Decision& d : r->decisions()) PrintDecisionRecord(d);
  PrintTrajectory(r->trajectory());
  if (r->goal_reached()) absl::PrintF("goal reached\n");
  PrintTiming(r->timing());
  return 0;
}

int RunExportMap(Invocation& inv) {
  absl::StatusOr<std::string> bytes =
      inv.client->ExportMap(inv.args[0], inv.call);
  if (!bytes.ok()) return ReportStatus(bytes.status());
  if (absl::Status s = WriteFile(inv.args[1], *bytes); !s.ok()) {
    return ReportStatus(s);
  }
  if (inv.json) {
    google::protobuf::Struct out;
    auto& fields = *out.mutable_fields();
    fields["vehicle_id"].set_string_value(inv.args[0]);
    fields["file"].set_string_value(inv.args[1]);
    fields["bytes"].set_number_value(static_cast<double>(bytes->size()));
    absl::PrintF("%s", Json(out));
  } else {
    absl::PrintF("wrote %d bytes of %s's map to %s\n", bytes->size(),
                 inv.args[0], inv.args[1]);
  }
  return 0;
}

int RunHealth(Invocation& inv) {
  const std::string service = inv.args.empty() ? "" : inv.args[0];
  absl::Status s = inv.client->HealthCheck(service, inv.call);
  if (!s.ok()) return ReportStatus(s);
  if (inv.json) {
    google::protobuf::Struct out;
    (*out.mutable_fields())["status"].set_string_value("SERVING");
    absl::PrintF("%s", Json(out));
  } else {
    absl::PrintF("SERVING\n");
  }
  return 0;
}

const std::vector<Command>& Commands() {
  static const auto* commands = new std::vector<Command>{
      {"create", {"VEHICLE"}, {}, {"config"}, {}, RunCreate},
      {"get", {"VEHICLE"}, {}, {"history"}, {}, RunGet},
      {"list", {}, {}, {}, {}, RunList},
      {"delete", {"VEHICLE"}, {}, {}, {}, RunDelete},
      {"import-map", {"VEHICLE", "FILE.bt"}, {}, {}, {}, RunImportMap},
      {"import-cloud",
       {"VEHICLE", "FILE"},
       {},
       {"origin", "stamp_s"},
       {"origin"},
       RunImportCloud},
      {"plan",
       {"VEHICLE"},
       {},
       {"goal", "from", "stamp_s", "samples_s"},
       {"goal"},
       RunPlan},
      {"classify",
       {"VEHICLE"},
       {},
       {"at", "stamp_s", "velocity"},
       {"at", "stamp_s"},
       RunClassify},
      {"best",
       {"VEHICLE"},
       {},
       {"at", "stamp_s", "velocity", "samples_s"},
       {"at", "stamp_s"},
       RunBest},
      {"step",
       {"VEHICLE"},
       {},
       {"at", "stamp_s", "velocity", "samples_s", "cloud", "origin"},
       {"at", "stamp_s"},
       RunStep},
      {"export-map", {"VEHICLE", "FILE.bt"}, {}, {}, {}, RunExportMap},
      {"health", {}, {"SERVICE"}, {}, {}, RunHealth},
  };
  return *commands;
}

bool Contains(const std::vector<const char*>& names, absl::string_view name) {
  for (const char* n : names) {
    if (name == n) return true;
  }
  return false;
}

template <size_t N>
bool Contains(const char* const (&names)[N], absl::string_view name) {
  for (const char* n : names) {
    if (name == n) return true;
  }
  return false;
}

// Parses argv into flags (absl flags, set through their parsers) and
// positional arguments. Accepts --name=value, --name value and -name=value;
// "--" ends the flags.
std::optional<UsageError> ParseArgs(int argc, char** argv,
                                    std::vector<std::string>* positional,
                                    std::set<std::string>* given, bool* help) {
  bool flags_done = false;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (flags_done || arg.size() < 2 || arg[0] != '-') {
      positional->push_back(arg);
      continue;
    }
    if (arg == "--") {
      flags_done = true;
      continue;
    }
    std::string body = arg.substr(arg[1] == '-' ? 2 : 1);
    const size_t eq = body.find('=');
    const std::string name = body.substr(0, eq);
    if (name == "help" || name == "h") {
      *help = true;
      return std::nullopt;
    }
    if (!Contains(kGlobalFlags, name) && !Contains(kCommandFlags, name)) {
      return UsageError{absl::StrCat("unknown flag --", name)};
    }
    std::string value;
    if (eq != std::string::npos) {
      value = body.substr(eq + 1);
    } else if (i + 1 < argc) {
      value = argv[++i];
    } else {
      return UsageError{absl::StrCat("--", name, " needs a value")};
    }
    absl::CommandLineFlag* flag = absl::FindCommandLineFlag(name);
    std::string error;
    if (flag == nullptr || !flag->ParseFrom(value, &error)) {
      return UsageError{absl::StrCat("--", name, "=", value, ": ", error)};
    }
    given->insert(name);
  }
  return std::nullopt;
}

int Main(int argc, char** argv) {
  std::vector<std::string> positional;
  std::set<std::string> given;
  bool help = false;
  if (std::optional<UsageError> e =
          ParseArgs(argc, argv, &positional, &given, &help);
      e.has_value()) {
    return ReportUsageError(*e);
  }
  if (help) {
    std::fputs(kUsage, stdout);
    return 0;
  }
  if (positional.empty()) return ReportUsageError({"no command given"});

  const Command* command = nullptr;
  for (const Command& c : Commands()) {
    if (positional[0] == c.name) command = &c;
  }
  if (command == nullptr) {
    return ReportUsageError(
        {absl::StrCat("unknown command \"", positional[0], "\"")});
  }
  Invocation inv;
  inv.args.assign(positional.begin() + 1, positional.end());
  const size_t min_args = command->args.size();
  const size_t max_args = min_args + command->optional_args.size();
  if (inv.args.size() < min_args) {
    return ReportUsageError({absl::StrCat(command->name, ": missing ",
                                          command->args[inv.args.size()])});
  }
  if (inv.args.size() > max_args) {
    return ReportUsageError({absl::StrCat(
        command->name, ": unexpected argument \"", inv.args[max_args], "\"")});
  }
  for (const std::string& name : given) {
    if (Contains(kCommandFlags, name) && !Contains(command->flags, name)) {
      return ReportUsageError(
          {absl::StrCat(command->name, ": --", name, " does not apply")});
    }
  }
  for (const char* name : command->required) {
    // An optional flag given as --name= is valueless: still missing.
    const absl::CommandLineFlag* flag = absl::FindCommandLineFlag(name);
    if (given.count(name) == 0 ||
        (flag != nullptr && flag->CurrentValue().empty())) {
      return ReportUsageError(
          {absl::StrCat(command->name, ": --", name, " is required")});
    }
  }
  if (given.count("origin") != 0 && !absl::GetFlag(FLAGS_origin).has_value()) {
    return ReportUsageError(
        {absl::StrCat(command->name, ": --origin is empty")});
  }
  if (command->name == std::string("step") && given.count("cloud") != 0 &&
      !absl::GetFlag(FLAGS_origin).has_value()) {
    return ReportUsageError({"step: --cloud needs --origin"});
  }
  if (command->name == std::string("step") && given.count("origin") != 0 &&
      absl::GetFlag(FLAGS_cloud).empty()) {
    return ReportUsageError({"step: --origin applies only with --cloud"});
  }

  const std::string format = absl::GetFlag(FLAGS_format);
  if (format != "text" && format != "json") {
    return ReportUsageError(
        {absl::StrCat("--format=", format, ": expected text or json")});
  }
  inv.json = format == "json";
  const double deadline_s = absl::GetFlag(FLAGS_deadline_s);
  if (!(deadline_s > 0) || !std::isfinite(deadline_s)) {
    return ReportUsageError(
        {absl::StrCat("--deadline_s=", deadline_s,
                      ": must be a positive number of seconds")});
  }
  if (absl::GetFlag(FLAGS_history) < 0) {
    return ReportUsageError({absl::StrCat(
        "--history=", absl::GetFlag(FLAGS_history), ": must not be negative")});
  }
  if (std::optional<double> dt = absl::GetFlag(FLAGS_samples_s);
      dt.has_value() && !(*dt > 0 && std::isfinite(*dt))) {
    return ReportUsageError(
        {absl::StrCat("--samples_s=", *dt, ": must be positive")});
  }
  if (std::optional<double> stamp = absl::GetFlag(FLAGS_stamp_s);
      stamp.has_value() && !std::isfinite(*stamp)) {
    return ReportUsageError(
        {absl::StrCat("--stamp_s=", *stamp, ": must be finite")});
  }

  blindspot::ClientOptions options;
  options.target = absl::GetFlag(FLAGS_target);
  options.default_deadline = absl::Seconds(deadline_s);
  blindspot::TlsFiles tls;
  tls.ca_file = absl::GetFlag(FLAGS_tls_ca);
  tls.cert_file = absl::GetFlag(FLAGS_tls_cert);
  tls.key_file = absl::GetFlag(FLAGS_tls_key);
  tls.server_name_override = absl::GetFlag(FLAGS_tls_server_name);
  if (!tls.ca_file.empty() || !tls.cert_file.empty() || !tls.key_file.empty()) {
    if (absl::Status s = blindspot::ConfigureTls(tls, &options); !s.ok()) {
      return ReportUsageError(
          {absl::StrCat("--tls_ca/--tls_cert/--tls_key: ", s.message()),
           /*show_usage=*/false});
    }
  } else if (!tls.server_name_override.empty()) {
    return ReportUsageError(
        {"--tls_server_name needs TLS (--tls_ca and/or --tls_cert/--tls_key)"});
  }
  absl::StatusOr<std::unique_ptr<blindspot::Client>> client =
      blindspot::Client::Connect(options);
  if (!client.ok()) {
    return ReportUsageError({absl::StrCat("--target=", options.target, ": ",
                                          client.status().message())});
  }
  inv.client = client->get();
  return command->run(inv);
}

}  // namespace

int main(int argc, char** argv) { return Main(argc, argv); }
