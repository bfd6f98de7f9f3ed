#include "server/persistence.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <optional>
#include <system_error>
#include <tuple>
#include <utility>
#include <variant>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"
#include "convert/convert.h"
#include "google/protobuf/util/json_util.h"

// The map is stored with OccupancyMap::ToOtBytes / FromOtBytes (bytes in
// memory: checksummed, and no file I/O under the vehicle's lock). The .ot
// format keeps every leaf's log-odds, so snapshot + log replay equals the
// live map cell by cell; .bt maps of stores written before the update log
// still load (each cell at the clamping log-odds of its state).
//
// The restored map continues the saved revision (AdvanceRevision), so
// clients never see it go backwards. A live candidate set's
// evaluated_revision is kept when the set was evaluated against the saved
// map, otherwise set to 0, which a loaded map (revision >= 1) never has, so
// the set is re-evaluated at the next decision exactly when the original's
// would have been.

namespace blindspot::server {

// The wire conversions (convert/convert.h).
using convert::FrameLimits;
using convert::FromProto;
using convert::OwnedSensorFrame;
using convert::ToProto;
using convert::ToSensorFrame;
using convert::ToSessionConfig;
namespace {

namespace fs = std::filesystem;

// 2: the config carries map.depth_integration. A version-1 state was
// written when depth images were always ray cast, so its vehicles are
// restored (and their logs replayed) with RAYCAST when the field is unset.
constexpr uint32_t kFormatVersion = 2;
constexpr char kStateFileName[] = "state.pb";
constexpr char kTmpSuffix[] = ".tmp";
// Appended to a vehicle directory being removed. '~' is not a vehicle id
// character, so such a name is never a vehicle.
constexpr char kRemovingSuffix[] = "~removing";
constexpr char kProbeName[] = "~write-probe";
constexpr char kLeaseFileName[] = "LEASE";

// "<hostname>:<pid>", the lease holder when StoreOptions::holder is empty.
std::string DefaultHolder() {
  char host[256] = {};
  if (::gethostname(host, sizeof(host) - 1) != 0 || host[0] == '\0') {
    std::snprintf(host, sizeof(host), "localhost");
  }
  return absl::StrCat(host, ":", ::getpid());
}
constexpr size_t kMaxVehicleIdLength = 128;

// FNV-1a, 64 bits: detects truncation and damage of the data files (not an
// authenticity check).
uint64_t Fnv1a64(absl::string_view bytes) {
  uint64_t hash = 14695981039346656037ull;
  for (const char c : bytes) {
    hash ^= static_cast<unsigned char>(c);
    hash *= 1099511628211ull;
  }
  return hash;
}

std::string JoinPath(absl::string_view dir, absl::string_view name) {
  return absl::StrCat(dir, "/", name);
}

absl::Status ErrnoError(int error_number, absl::string_view what,
                        absl::string_view path) {
  return absl::ErrnoToStatus(error_number, absl::StrCat(what, " '", path, "'"));
}

absl::Status FsyncDir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return ErrnoError(errno, "cannot open directory", dir);
  absl::Status status;
  if (::fsync(fd) != 0) status = ErrnoError(errno, "cannot fsync", dir);
  ::close(fd);
  return status;
}

// Creates `dir` when missing; fsyncs its parent when it did.
absl::Status MakeDir(const std::string& dir, const std::string& parent) {
  if (::mkdir(dir.c_str(), 0755) == 0) return FsyncDir(parent);
  if (errno != EEXIST) {
    return ErrnoError(errno, "cannot create directory", dir);
  }
  struct stat st;
  if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
    return absl::FailedPreconditionError(
        absl::StrCat("'", dir, "' exists and is not a directory"));
  }
  return absl::OkStatus();
}

// Writes `bytes` to dir/name.tmp, fsyncs it and renames it to dir/name. The
// caller fsyncs the directory (once for a group of files).
absl::Status WriteFileDurably(const std::string& dir, const std::string& name,
                              absl::string_view bytes) {
  const std::string path = JoinPath(dir, name);
  const std::string tmp = absl::StrCat(path, kTmpSuffix);
  const int fd =
      ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return ErrnoError(errno, "cannot create", tmp);
  absl::Status status;
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      status = ErrnoError(errno, "cannot write", tmp);
      break;
    }
    done += static_cast<size_t>(n);
  }
  if (status.ok() && ::fsync(fd) != 0) {
    status = ErrnoError(errno, "cannot fsync", tmp);
  }
  if (::close(fd) != 0 && status.ok()) {
    status = ErrnoError(errno, "cannot close", tmp);
  }
  if (status.ok() && ::rename(tmp.c_str(), path.c_str()) != 0) {
    status = ErrnoError(errno, "cannot rename to", path);
  }
  if (!status.ok()) ::unlink(tmp.c_str());
  return status;
}

absl::StatusOr<std::string> ReadWholeFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return ErrnoError(errno, "cannot open", path);
  std::string bytes;
  struct stat st;
  if (::fstat(fd, &st) == 0 && st.st_size > 0) {
    bytes.reserve(static_cast<size_t>(st.st_size));
  }
  char buffer[1 << 16];
  while (true) {
    const ssize_t n = ::read(fd, buffer, sizeof(buffer));
    if (n < 0) {
      if (errno == EINTR) continue;
      const int error_number = errno;
      ::close(fd);
      return ErrnoError(error_number, "cannot read", path);
    }
    if (n == 0) break;
    bytes.append(buffer, static_cast<size_t>(n));
  }
  ::close(fd);
  return bytes;
}

// The generation number in "map.<n>.bt", "config.<n>.json" and their
// temporaries; nullopt for other names.
std::optional<uint64_t> GenerationOf(absl::string_view name) {
  for (absl::string_view prefix : {"map.", "config.", "log."}) {
    if (!absl::ConsumePrefix(&name, prefix)) continue;
    const size_t dot = name.find('.');
    uint64_t generation = 0;
    if (dot == absl::string_view::npos ||
        !absl::SimpleAtoi(name.substr(0, dot), &generation)) {
      return std::nullopt;
    }
    return generation;
  }
  return std::nullopt;
}

// Whether a file of a vehicle directory is one the store writes (so that
// cleaning up never deletes what someone else put there).
bool IsStoreFile(absl::string_view name) {
  return GenerationOf(name).has_value() ||
         absl::StartsWith(name, kStateFileName);
}

std::string ConfigFileName(uint64_t generation) {
  return absl::StrCat("config.", generation, ".json");
}
std::string MapFileName(uint64_t generation) {
  return absl::StrCat("map.", generation, ".ot");
}
std::string LogFileName(uint64_t generation) {
  return absl::StrCat("log.", generation, ".wal");
}
bool IsLogFileName(absl::string_view name) {
  return absl::StartsWith(name, "log.") && absl::EndsWith(name, ".wal");
}

// Update log framing: [u32 length][u64 FNV-1a 64 of the payload][payload],
// little endian.
constexpr size_t kRecordHeaderBytes = 12;

void PutLe(uint64_t value, int bytes, char* out) {
  for (int i = 0; i < bytes; ++i) {
    out[i] = static_cast<char>((value >> (8 * i)) & 0xff);
  }
}
uint64_t GetLe(const char* in, int bytes) {
  uint64_t value = 0;
  for (int i = 0; i < bytes; ++i) {
    value |= uint64_t{static_cast<unsigned char>(in[i])} << (8 * i);
  }
  return value;
}

// Writes all of `bytes` at the end of fd (O_APPEND); the errno on failure.
int WriteAll(int fd, absl::string_view bytes) {
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    done += static_cast<size_t>(n);
  }
  return 0;
}

// The log generations present in `dir` at or above `from`, ascending.
std::vector<uint64_t> LogGenerations(const std::string& dir, uint64_t from) {
  std::vector<uint64_t> out;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!IsLogFileName(name)) continue;
    const std::optional<uint64_t> g = GenerationOf(name);
    if (g && *g >= from && name == LogFileName(*g)) out.push_back(*g);
  }
  std::sort(out.begin(), out.end());
  return out;
}

// A file name recorded in state.pb: a plain name inside the directory.
bool IsPlainFileName(const std::string& name) {
  return !name.empty() && name != "." && name != ".." &&
         name.find('/') == std::string::npos &&
         name.find('\0') == std::string::npos;
}

// Reads dir/ref.name and checks it against the size and checksum state.pb
// recorded; DataLoss naming the file otherwise.
absl::StatusOr<std::string> ReadVerified(const std::string& dir,
                                         const persist::FileRef& ref,
                                         absl::string_view field) {
  if (!IsPlainFileName(ref.name())) {
    return absl::DataLossError(absl::StrCat("'", JoinPath(dir, kStateFileName),
                                            "': ", field, ".name '", ref.name(),
                                            "' is not a file name"));
  }
  const std::string path = JoinPath(dir, ref.name());
  absl::StatusOr<std::string> bytes = ReadWholeFile(path);
  if (!bytes.ok()) return bytes.status();
  if (bytes->size() != ref.size_bytes()) {
    return absl::DataLossError(
        absl::StrCat("'", path, "' has ", bytes->size(), " bytes, ",
                     kStateFileName, " expects ", ref.size_bytes(),
                     " (truncated, or not the file this state belongs to)"));
  }
  if (Fnv1a64(*bytes) != ref.fnv1a64()) {
    return absl::DataLossError(absl::StrCat(
        "'", path, "' does not match the checksum in ", kStateFileName,
        " (damaged, or not the file this state "
        "belongs to)"));
  }
  return bytes;
}

persist::FileRef MakeFileRef(const std::string& name, absl::string_view bytes) {
  persist::FileRef ref;
  ref.set_name(name);
  ref.set_size_bytes(bytes.size());
  ref.set_fnv1a64(Fnv1a64(bytes));
  return ref;
}

persist::VehicleSnapshot ToSnapshotProto(
    const session::SessionSnapshot& snapshot) {
  persist::VehicleSnapshot out;
  if (snapshot.active) {
    ToProto(snapshot.active->trajectory, snapshot.active->start_stamp_s,
            snapshot.active->id, /*sample_interval_s=*/0.0,
            out.mutable_active_trajectory());
    *out.mutable_local_goal() = ToProto(snapshot.active->local_goal);
    *out.mutable_planned_from() = ToProto(snapshot.active->planned_from);
    out.set_active_emergency_hold(snapshot.active->emergency_hold);
    out.set_active_emergency_stop(snapshot.active->emergency_stop);
    out.set_active_unoptimized_fallback(snapshot.active->unoptimized_fallback);
    if (snapshot.active->blind_release_local_s) {
      out.set_active_blind_release_local_s(
          *snapshot.active->blind_release_local_s);
    }
  }
  if (snapshot.last_collision_check_stamp_s) {
    out.set_last_collision_check_stamp_s(
        *snapshot.last_collision_check_stamp_s);
  }
  out.set_ego_replan_pending(snapshot.ego_replan_pending);
  if (snapshot.ego_planner) {
    const initial::EgoPlannerState& e = *snapshot.ego_planner;
    persist::EgoPlannerSnapshot* w = out.mutable_ego_planner();
    w->set_has_reference(e.has_reference);
    *w->mutable_reference_start_p() = ToProto(e.reference_start.p);
    *w->mutable_reference_start_v() = ToProto(e.reference_start.v);
    *w->mutable_goal() = ToProto(e.goal);
    w->set_last_progress_time_s(e.last_progress_time_s);
    *w->mutable_local_target_p() = ToProto(e.local_target.p);
    *w->mutable_local_target_v() = ToProto(e.local_target.v);
    w->set_local_target_is_final_goal(e.local_target.is_final_goal);
    w->set_have_new_target(e.have_new_target);
    w->set_continuous_failures(e.continuous_failures);
    if (e.previous) {
      trajectory::PiecewiseTrajectory previous;
      previous.Append(*e.previous).IgnoreError();  // first segment
      ToProto(previous, 0.0, 0, /*sample_interval_s=*/0.0,
              w->mutable_previous());
    }
    w->set_rng_state(e.rng_state);
  }
  if (snapshot.goal) *out.mutable_goal() = ToProto(*snapshot.goal);
  if (snapshot.last_stamp_s) out.set_last_stamp_s(*snapshot.last_stamp_s);
  if (snapshot.last_map_stamp_s) {
    out.set_last_map_stamp_s(*snapshot.last_map_stamp_s);
  }
  *out.mutable_last_position() = ToProto(snapshot.last_position);
  out.set_next_trajectory_id(snapshot.next_trajectory_id);
  out.set_goal_reached(snapshot.goal_reached);
  *out.mutable_counters() = ToProto(snapshot.counters);
  if (snapshot.candidates) {
    *out.mutable_candidates() = ToProto(*snapshot.candidates);
  }
  if (snapshot.window_origin) {
    out.mutable_window_origin()->set_x(snapshot.window_origin->x());
    out.mutable_window_origin()->set_y(snapshot.window_origin->y());
    out.mutable_window_origin()->set_z(snapshot.window_origin->z());
  }
  return out;
}

absl::Status FiniteOrDataLoss(double value, absl::string_view field) {
  if (std::isfinite(value)) return absl::OkStatus();
  return absl::DataLossError(absl::StrCat(field, " is not finite"));
}

// `restored_map_revision`: the revision of the map the session is restored
// with (see the top of this file).
absl::StatusOr<session::SessionSnapshot> FromSnapshotProto(
    const persist::VehicleSnapshot& in, uint64_t restored_map_revision) {
  session::SessionSnapshot out;
  if (in.has_active_trajectory()) {
    const v1::Trajectory& wire = in.active_trajectory();
    absl::StatusOr<trajectory::PiecewiseTrajectory> trajectory =
        FromProto(wire, "active_trajectory");
    if (!trajectory.ok()) return trajectory.status();
    if (absl::Status s = FiniteOrDataLoss(wire.start_stamp_s(),
                                          "active_trajectory.start_stamp_s");
        !s.ok()) {
      return s;
    }
    absl::StatusOr<Eigen::Vector3d> local_goal =
        FromProto(in.local_goal(), "local_goal");
    if (!local_goal.ok()) return local_goal.status();
    absl::StatusOr<Eigen::Vector3d> planned_from =
        FromProto(in.planned_from(), "planned_from");
    if (!planned_from.ok()) return planned_from.status();
    session::SessionSnapshot::ActiveTrajectory active;
    active.trajectory = *std::move(trajectory);
    active.start_stamp_s = wire.start_stamp_s();
    active.id = wire.trajectory_id();
    active.local_goal = *local_goal;
    active.planned_from = *planned_from;
    active.emergency_hold = in.active_emergency_hold();
    active.emergency_stop = in.active_emergency_stop();
    active.unoptimized_fallback = in.active_unoptimized_fallback();
    if (in.has_active_blind_release_local_s()) {
      if (absl::Status s = FiniteOrDataLoss(in.active_blind_release_local_s(),
                                            "active_blind_release_local_s");
          !s.ok()) {
        return s;
      }
      active.blind_release_local_s = in.active_blind_release_local_s();
    }
    out.active = std::move(active);
  }
  if (in.has_last_collision_check_stamp_s()) {
    if (absl::Status s = FiniteOrDataLoss(in.last_collision_check_stamp_s(),
                                          "last_collision_check_stamp_s");
        !s.ok()) {
      return s;
    }
    out.last_collision_check_stamp_s = in.last_collision_check_stamp_s();
  }
  out.ego_replan_pending = in.ego_replan_pending();
  if (in.has_ego_planner()) {
    const persist::EgoPlannerSnapshot& w = in.ego_planner();
    initial::EgoPlannerState e;
    e.has_reference = w.has_reference();
    for (auto [wire, field, dst] :
         {std::make_tuple(&w.reference_start_p(),
                          "ego_planner.reference_start_p",
                          &e.reference_start.p),
          std::make_tuple(&w.reference_start_v(),
                          "ego_planner.reference_start_v",
                          &e.reference_start.v),
          std::make_tuple(&w.goal(), "ego_planner.goal", &e.goal),
          std::make_tuple(&w.local_target_p(), "ego_planner.local_target_p",
                          &e.local_target.p),
          std::make_tuple(&w.local_target_v(), "ego_planner.local_target_v",
                          &e.local_target.v)}) {
      absl::StatusOr<Eigen::Vector3d> v = FromProto(*wire, field);
      if (!v.ok()) return v.status();
      *dst = *v;
    }
    if (absl::Status s = FiniteOrDataLoss(w.last_progress_time_s(),
                                          "ego_planner.last_progress_time_s");
        !s.ok()) {
      return s;
    }
    e.last_progress_time_s = w.last_progress_time_s();
    e.local_target.is_final_goal = w.local_target_is_final_goal();
    e.have_new_target = w.have_new_target();
    e.continuous_failures = w.continuous_failures();
    if (w.has_previous()) {
      absl::StatusOr<trajectory::PiecewiseTrajectory> previous =
          FromProto(w.previous(), "ego_planner.previous");
      if (!previous.ok()) return previous.status();
      const auto* spline =
          previous->num_segments() == 1
              ? std::get_if<trajectory::UniformBspline>(&previous->segment(0))
              : nullptr;
      if (spline == nullptr) {
        return absl::DataLossError(
            "ego_planner.previous must be one B-spline segment");
      }
      e.previous = *spline;
    }
    e.rng_state = w.rng_state();
    out.ego_planner = std::move(e);
  }
  if (in.has_goal()) {
    absl::StatusOr<Eigen::Vector3d> goal = FromProto(in.goal(), "goal");
    if (!goal.ok()) return goal.status();
    out.goal = *goal;
  }
  if (in.has_last_stamp_s()) {
    if (absl::Status s = FiniteOrDataLoss(in.last_stamp_s(), "last_stamp_s");
        !s.ok()) {
      return s;
    }
    out.last_stamp_s = in.last_stamp_s();
  }
  if (in.has_last_map_stamp_s()) {
    if (absl::Status s =
            FiniteOrDataLoss(in.last_map_stamp_s(), "last_map_stamp_s");
        !s.ok()) {
      return s;
    }
    out.last_map_stamp_s = in.last_map_stamp_s();
  }
  absl::StatusOr<Eigen::Vector3d> last_position =
      FromProto(in.last_position(), "last_position");
  if (!last_position.ok()) return last_position.status();
  out.last_position = *last_position;
  out.next_trajectory_id = in.next_trajectory_id();
  out.goal_reached = in.goal_reached();
  out.counters = FromProto(in.counters());
  if (in.has_candidates()) {
    absl::StatusOr<occlusion::CandidateSet> candidates =
        FromProto(in.candidates(), "candidates");
    if (!candidates.ok()) return candidates.status();
    candidates->evaluated_revision =
        candidates->evaluated_revision == in.map_revision()
            ? restored_map_revision
            : 0;
    out.candidates = *std::move(candidates);
  }
  if (in.has_window_origin()) {
    out.window_origin = map::Index3(
        in.window_origin().x(), in.window_origin().y(), in.window_origin().z());
  }
  return out;
}

absl::Status Prefixed(const absl::Status& status, absl::string_view prefix) {
  if (status.ok()) return status;
  return absl::Status(status.code(),
                      absl::StrCat(prefix, ": ", status.message()));
}

// Best effort: deletes the store's own files in `dir` other than `keep`.
// Update logs of generation >= min_log_generation are kept too.
void RemoveStaleFiles(const std::string& dir,
                      const std::vector<std::string>& keep,
                      uint64_t min_log_generation) {
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!IsStoreFile(name)) continue;
    if (std::find(keep.begin(), keep.end(), name) != keep.end()) continue;
    if (IsLogFileName(name) && absl::EndsWith(name, ".wal")) {
      const std::optional<uint64_t> g = GenerationOf(name);
      if (g && *g >= min_log_generation) continue;
    }
    std::error_code remove_ec;
    if (it->is_regular_file(remove_ec)) fs::remove(it->path(), remove_ec);
  }
}

}  // namespace

bool IsValidStoredVehicleId(const std::string& vehicle_id) {
  if (vehicle_id.empty() || vehicle_id.size() > kMaxVehicleIdLength ||
      vehicle_id == "." || vehicle_id == "..") {
    return false;
  }
  for (const char c : vehicle_id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') ||
                    (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
    if (!ok) return false;
  }
  return true;
}

namespace {

absl::Status CheckVehicleId(const std::string& vehicle_id) {
  if (IsValidStoredVehicleId(vehicle_id)) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat("vehicle_id '", vehicle_id,
                   "' must be 1-128 characters of [A-Za-z0-9._-] and not "
                   "'.' or '..'"));
}

}  // namespace

uint64_t VehicleRecord::size_bytes() const {
  return config_json_.size() + map_bt_.size() + snapshot_.ByteSizeLong();
}

VehicleStore::LogFile::~LogFile() {
  if (fd >= 0) ::close(fd);
}

VehicleStore::VehicleStore(std::string data_dir, int lock_fd,
                           const StoreOptions& options)
    : data_dir_(std::move(data_dir)),
      vehicles_dir_(JoinPath(data_dir_, "vehicles")),
      lock_fd_(lock_fd),
      options_(options) {
  if (options_.durability == Durability::kBatched) {
    flusher_ = std::thread([this] { FlusherLoop(); });
  }
}

VehicleStore::~VehicleStore() {
  if (flusher_.joinable()) {
    {
      absl::MutexLock lock(&mu_);
      stop_flusher_ = true;
    }
    flusher_.join();
  }
  // Last flush: a clean close leaves every acknowledged record durable;
  // then the leases go.
  absl::MutexLock lock(&mu_);
  for (auto& [id, slot] : slots_) {
    absl::MutexLock slot_lock(&slot->mu);
    {
      absl::MutexLock log_lock(&slot->log_mu);
      if (slot->log != nullptr && slot->log->unsynced) {
        ::fdatasync(slot->log->fd);
        slot->log->unsynced = false;
      }
      slot->log.reset();
    }
    if (slot->lease_fd >= 0) ::close(slot->lease_fd);
    slot->lease_fd = -1;
  }
  if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
}

void VehicleStore::FlusherLoop() {
  for (;;) {
    std::vector<std::shared_ptr<VehicleSlot>> slots;
    {
      absl::MutexLock lock(&mu_);
      mu_.AwaitWithTimeout(absl::Condition(&stop_flusher_),
                           options_.batch_interval);
      if (stop_flusher_) return;
      slots.reserve(slots_.size());
      for (auto& [id, slot] : slots_) slots.push_back(slot);
    }
    for (const std::shared_ptr<VehicleSlot>& slot : slots) {
      std::shared_ptr<LogFile> log;
      {
        absl::MutexLock lock(&slot->log_mu);
        if (slot->log == nullptr || !slot->log->unsynced) continue;
        log = slot->log;
        log->unsynced = false;
      }
      log_syncs_.fetch_add(1);
      if (::fdatasync(log->fd) != 0) {
        const int error_number = errno;
        std::fprintf(stderr,
                     "blindspot-server: durability: cannot fdatasync '%s': "
                     "%s; the vehicle is marked for a snapshot\n",
                     log->path.c_str(), std::strerror(error_number));
        absl::MutexLock lock(&slot->log_mu);
        slot->needs_snapshot = true;
      }
    }
  }
}

absl::StatusOr<std::unique_ptr<VehicleStore>> VehicleStore::Open(
    const std::string& data_dir_in) {
  return Open(data_dir_in, StoreOptions());
}

absl::StatusOr<std::unique_ptr<VehicleStore>> VehicleStore::Open(
    const std::string& data_dir_in, const StoreOptions& options) {
  if (data_dir_in.empty()) {
    return absl::InvalidArgumentError("data_dir must not be empty");
  }
  if (options.durability == Durability::kBatched &&
      options.batch_interval <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        "durability batch interval must be > 0 with the batched policy");
  }
  std::string data_dir = data_dir_in;
  while (data_dir.size() > 1 && data_dir.back() == '/') data_dir.pop_back();
  {
    std::error_code ec;
    fs::create_directories(data_dir, ec);
    if (ec) {
      return ErrnoError(ec.value(), "cannot create data_dir", data_dir);
    }
  }
  // No lock on the whole directory: stores (replicas) may share it; each
  // vehicle is written only under its lease (persistence.h).
  StoreOptions effective = options;
  if (effective.holder.empty()) effective.holder = DefaultHolder();
  std::unique_ptr<VehicleStore> store(
      new VehicleStore(data_dir, /*lock_fd=*/-1, effective));
  if (absl::Status s = MakeDir(store->vehicles_dir_, data_dir); !s.ok()) {
    return s;
  }
  // Writable: a probe file (the lock file may have existed already).
  const std::string probe =
      JoinPath(store->vehicles_dir_, absl::StrCat(kProbeName, ".", ::getpid()));
  const int probe_fd =
      ::open(probe.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (probe_fd < 0) {
    return ErrnoError(errno, "data_dir is not writable: cannot create", probe);
  }
  ::close(probe_fd);
  ::unlink(probe.c_str());
  // Finish removals a crash interrupted.
  std::error_code ec;
  for (fs::directory_iterator it(store->vehicles_dir_, ec), end;
       !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (absl::EndsWith(name, kRemovingSuffix)) {
      std::error_code remove_ec;
      fs::remove_all(it->path(), remove_ec);
    }
  }
  if (ec) {
    return ErrnoError(ec.value(), "cannot list", store->vehicles_dir_);
  }
  return store;
}

std::string VehicleStore::VehicleDir(const std::string& vehicle_id) const {
  return JoinPath(vehicles_dir_, vehicle_id);
}

std::shared_ptr<VehicleStore::VehicleSlot> VehicleStore::Slot(
    const std::string& vehicle_id) {
  absl::MutexLock lock(&mu_);
  std::shared_ptr<VehicleSlot>& slot = slots_[vehicle_id];
  if (!slot) slot = std::make_shared<VehicleSlot>();
  return slot;
}

absl::StatusOr<VehicleRecord> VehicleStore::Capture(
    const std::string& vehicle_id, session::VehicleSession& session) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  VehicleRecord record;
  {
    const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
    absl::MutexLock lock(&slot->mu);
    if (absl::Status s = AcquireLeaseLocked(vehicle_id, *slot); !s.ok()) {
      return s;
    }
    record.removals_seen_ = slot->removals;
  }

  google::protobuf::util::JsonPrintOptions json_options;
  json_options.add_whitespace = true;
  json_options.preserve_proto_field_names = true;
  const auto json_status = google::protobuf::util::MessageToJsonString(
      ToProto(session.config()), &record.config_json_, json_options);
  if (!json_status.ok()) {
    return absl::InternalError(
        absl::StrCat("vehicle '", vehicle_id,
                     "': cannot print the config: ", json_status.ToString()));
  }

  absl::StatusOr<std::string> map_ot = session.mutable_map().ToOtBytes();
  if (!map_ot.ok()) {
    return Prefixed(map_ot.status(),
                    absl::StrCat("vehicle '", vehicle_id, "'"));
  }
  record.map_bt_ = *std::move(map_ot);

  record.snapshot_ = ToSnapshotProto(session.Snapshot());
  record.snapshot_.set_format_version(kFormatVersion);
  record.snapshot_.set_vehicle_id(vehicle_id);
  record.snapshot_.set_map_revision(session.map().revision());

  // The next generation, and its (empty) update log: the updates after this
  // capture go there, so snapshot + this log continues exactly from here.
  const std::string dir = VehicleDir(vehicle_id);
  if (absl::Status s = MakeDir(dir, vehicles_dir_); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  // Under log_mu: captures of one id get distinct, increasing generations.
  absl::ReleasableMutexLock log_lock(&slot->log_mu);
  uint64_t generation = slot->last_generation + 1;
  {
    std::error_code ec;
    for (fs::directory_iterator it(dir, ec), end; !ec && it != end;
         it.increment(ec)) {
      if (std::optional<uint64_t> g =
              GenerationOf(it->path().filename().string())) {
        generation = std::max(generation, *g + 1);
      }
    }
    if (ec) return ErrnoError(ec.value(), "cannot list", dir);
  }
  slot->last_generation = generation;
  auto log = std::make_shared<LogFile>();
  log->path = JoinPath(dir, LogFileName(generation));
  log->fd = ::open(log->path.c_str(),
                   O_WRONLY | O_CREAT | O_TRUNC | O_APPEND | O_CLOEXEC, 0644);
  if (log->fd < 0) return ErrnoError(errno, "cannot create", log->path);
  if (absl::Status s = FsyncDir(dir); !s.ok()) return s;
  std::shared_ptr<LogFile> previous = std::move(slot->log);
  slot->log = std::move(log);
  log_lock.Release();
  // Its records stay needed until the new state.pb is in place.
  if (previous != nullptr && previous->unsynced) ::fdatasync(previous->fd);
  record.generation_ = generation;
  record.snapshot_.set_log_file(LogFileName(generation));
  return record;
}

absl::Status VehicleStore::Write(const VehicleRecord& record) {
  const std::string& vehicle_id = record.vehicle_id();
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  if (slot->removals != record.removals_seen_) {
    return absl::AbortedError(
        absl::StrCat("vehicle '", vehicle_id,
                     "' was removed after this record was captured; "
                     "not written"));
  }
  if (slot->lease_fd < 0) {
    return absl::AbortedError(
        absl::StrCat("vehicle '", vehicle_id,
                     "': its lease was released after this record was "
                     "captured; not written"));
  }
  if (record.generation_ <= slot->committed_generation) {
    // Superseded: a record captured later (it holds this one's state and
    // more) is already in place.
    return absl::OkStatus();
  }
  const std::string dir = VehicleDir(vehicle_id);
  if (absl::Status s = MakeDir(dir, vehicles_dir_); !s.ok()) return s;

  // Capture chose a generation above every one present (its log is the
  // newest file), so the committed files are never overwritten before
  // state.pb names the new ones.
  const uint64_t generation = record.generation_;
  const std::string config_name = ConfigFileName(generation);
  const std::string map_name = MapFileName(generation);

  // 1. The data files, durable before anything refers to them.
  if (absl::Status s = WriteFileDurably(dir, config_name, record.config_json_);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = WriteFileDurably(dir, map_name, record.map_bt_);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = FsyncDir(dir); !s.ok()) return s;

  // 2. The commit record.
  persist::VehicleSnapshot snapshot = record.snapshot_;
  snapshot.set_generation(generation);
  *snapshot.mutable_config_file() =
      MakeFileRef(config_name, record.config_json_);
  *snapshot.mutable_map_file() = MakeFileRef(map_name, record.map_bt_);
  persist::StateFile state;
  if (!snapshot.SerializeToString(state.mutable_snapshot())) {
    return absl::InternalError(absl::StrCat(
        "vehicle '", vehicle_id, "': cannot serialize the snapshot"));
  }
  state.set_snapshot_fnv1a64(Fnv1a64(state.snapshot()));
  std::string state_bytes;
  if (!state.SerializeToString(&state_bytes)) {
    return absl::InternalError(absl::StrCat(
        "vehicle '", vehicle_id, "': cannot serialize ", kStateFileName));
  }
  if (absl::Status s = WriteFileDurably(dir, kStateFileName, state_bytes);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = FsyncDir(dir); !s.ok()) return s;

  slot->committed_generation = generation;

  // 3. The previous generation (its logs too) and any leftovers.
  RemoveStaleFiles(dir, {kStateFileName, config_name, map_name}, generation);
  return absl::OkStatus();
}

absl::Status VehicleStore::Save(const std::string& vehicle_id,
                                session::VehicleSession& session) {
  absl::StatusOr<VehicleRecord> record = Capture(vehicle_id, session);
  if (!record.ok()) return record.status();
  return Write(*record);
}

absl::StatusOr<StoredVehicle> VehicleStore::LoadOne(
    const std::string& vehicle_id, const session::SessionConfig& defaults,
    VehicleSlot& slot, std::vector<std::string>* warnings) {
  const std::string dir = VehicleDir(vehicle_id);
  {
    // Nothing stored: NotFound without creating anything.
    struct stat st;
    if (::stat(JoinPath(dir, kStateFileName).c_str(), &st) != 0 &&
        errno == ENOENT) {
      return absl::NotFoundError(
          absl::StrCat("'", JoinPath(dir, kStateFileName),
                       "' is missing (the vehicle is not stored, or its first "
                       "save did not complete)"));
    }
  }
  if (absl::Status s = AcquireLeaseLocked(vehicle_id, slot); !s.ok()) {
    return s;
  }
  const std::string state_path = JoinPath(dir, kStateFileName);

  // state.pb: present, intact, ours, and for this vehicle.
  {
    struct stat st;
    if (::stat(state_path.c_str(), &st) != 0 && errno == ENOENT) {
      return absl::NotFoundError(absl::StrCat(
          "'", state_path, "' is missing (the first save did not complete)"));
    }
  }
  absl::StatusOr<std::string> state_bytes = ReadWholeFile(state_path);
  if (!state_bytes.ok()) return state_bytes.status();
  persist::StateFile state;
  if (!state.ParseFromString(*state_bytes) || !state.has_snapshot_fnv1a64()) {
    return absl::DataLossError(absl::StrCat(
        "'", state_path, "' is not a complete state file (truncated?)"));
  }
  if (Fnv1a64(state.snapshot()) != state.snapshot_fnv1a64()) {
    return absl::DataLossError(
        absl::StrCat("'", state_path, "' fails its checksum (damaged)"));
  }
  persist::VehicleSnapshot snapshot;
  if (!snapshot.ParseFromString(state.snapshot())) {
    return absl::DataLossError(
        absl::StrCat("'", state_path, "': the snapshot does not parse"));
  }
  if (snapshot.format_version() == 0 ||
      snapshot.format_version() > kFormatVersion) {
    return absl::FailedPreconditionError(absl::StrCat(
        "'", state_path, "' has format_version ", snapshot.format_version(),
        "; this server reads 1 to ", kFormatVersion));
  }
  if (snapshot.vehicle_id() != vehicle_id) {
    return absl::DataLossError(absl::StrCat("'", state_path,
                                            "' belongs to vehicle_id '",
                                            snapshot.vehicle_id(), "'"));
  }

  // The config.
  absl::StatusOr<std::string> config_json =
      ReadVerified(dir, snapshot.config_file(), "config_file");
  if (!config_json.ok()) return config_json.status();
  const std::string config_path = JoinPath(dir, snapshot.config_file().name());
  v1::VehicleConfig config;
  google::protobuf::util::JsonParseOptions parse_options;
  parse_options.ignore_unknown_fields = false;
  if (const auto s = google::protobuf::util::JsonStringToMessage(
          *config_json, &config, parse_options);
      !s.ok()) {
    return absl::DataLossError(absl::StrCat(
        "'", config_path, "' is not a VehicleConfig: ", s.ToString()));
  }
  if (snapshot.format_version() < 2 &&
      config.map().depth_integration() == v1::DEPTH_INTEGRATION_UNSPECIFIED) {
    config.mutable_map()->set_depth_integration(v1::DEPTH_INTEGRATION_RAYCAST);
  }
  absl::StatusOr<session::SessionConfig> session_config =
      ToSessionConfig(config, defaults);
  if (!session_config.ok()) {
    return Prefixed(session_config.status(),
                    absl::StrCat("'", config_path, "'"));
  }

  // The map (Restore puts its window where it was).
  absl::StatusOr<std::string> map_bytes =
      ReadVerified(dir, snapshot.map_file(), "map_file");
  if (!map_bytes.ok()) return map_bytes.status();
  const std::string map_path = JoinPath(dir, snapshot.map_file().name());
  // A map of revision 0 was never changed, so it is empty: created as such
  // it keeps revision 0 (a load counts as a change), and a replayed log
  // gives the live revisions exactly.
  absl::StatusOr<map::OccupancyMap> map =
      absl::EndsWith(snapshot.map_file().name(), ".bt")
          ? map::OccupancyMap::FromBtBytes(*map_bytes, session_config->map)
      : snapshot.map_revision() == 0
          ? map::OccupancyMap::Create(session_config->map)
          : map::OccupancyMap::FromOtBytes(*map_bytes, session_config->map);
  if (!map.ok()) {
    return absl::DataLossError(
        absl::StrCat("'", map_path, "': ", map.status().message()));
  }

  // The session.
  map->AdvanceRevision(snapshot.map_revision());  // continue the count
  absl::StatusOr<session::SessionSnapshot> session_snapshot =
      FromSnapshotProto(snapshot, map->revision());
  if (!session_snapshot.ok()) {
    return absl::DataLossError(absl::StrCat(
        "'", state_path, "': ", session_snapshot.status().message()));
  }
  absl::StatusOr<std::unique_ptr<session::VehicleSession>> restored =
      session::VehicleSession::Restore(*session_config, *std::move(map),
                                       *session_snapshot);
  if (!restored.ok()) {
    return Prefixed(restored.status(),
                    absl::StrCat("'", dir, "': cannot restore the session"));
  }
  if (session_snapshot->window_origin && (*restored)->map().window().origin() !=
                                             *session_snapshot->window_origin) {
    return absl::InternalError(absl::StrCat(
        "'", dir, "': the map's window was not restored to window_origin"));
  }

  // The update log: the named generation and every later one, in order.
  std::shared_ptr<LogFile> active_log;
  if (!snapshot.log_file().empty()) {
    std::optional<uint64_t> first = GenerationOf(snapshot.log_file());
    if (!first || snapshot.log_file() != LogFileName(*first)) {
      return absl::DataLossError(absl::StrCat("'", state_path, "': log_file '",
                                              snapshot.log_file(),
                                              "' is not an update log name"));
    }
    const std::vector<uint64_t> generations = LogGenerations(dir, *first);
    if (generations.empty() || generations.front() != *first) {
      return absl::DataLossError(
          absl::StrCat("'", JoinPath(dir, snapshot.log_file()), "' (named by ",
                       kStateFileName, ") is missing"));
    }
    const FrameLimits limits{std::numeric_limits<int64_t>::max()};
    for (size_t i = 0; i < generations.size(); ++i) {
      const bool last = i + 1 == generations.size();
      const std::string path = JoinPath(dir, LogFileName(generations[i]));
      absl::StatusOr<std::string> bytes = ReadWholeFile(path);
      if (!bytes.ok()) return bytes.status();
      size_t offset = 0;
      uint64_t index = 0;
      while (offset < bytes->size()) {
        const size_t left = bytes->size() - offset;
        const char* head = bytes->data() + offset;
        const uint64_t length = left >= kRecordHeaderBytes ? GetLe(head, 4) : 0;
        const bool complete =
            left >= kRecordHeaderBytes && length <= left - kRecordHeaderBytes;
        const bool intact =
            complete &&
            Fnv1a64(absl::string_view(head + kRecordHeaderBytes, length)) ==
                GetLe(head + 4, 8);
        if (!intact) {
          // The last record of the newest log may be torn by a crash
          // mid-append (never acknowledged); anything else is damage.
          const bool at_end =
              !complete ||
              offset + kRecordHeaderBytes + length == bytes->size();
          if (last && at_end) {
            if (warnings != nullptr) {
              warnings->push_back(absl::StrCat(
                  "vehicle '", vehicle_id, "': '", path, "': the last ", left,
                  " bytes (record ", index,
                  ") are a torn record (a crash mid-append); ignored"));
            }
            break;
          }
          return absl::DataLossError(absl::StrCat(
              "'", path, "': record ", index, " at byte ", offset, " is ",
              complete ? "damaged (checksum)" : "truncated",
              " and is not the last record"));
        }
        persist::MapUpdateRecord update;
        if (!update.ParseFromArray(head + kRecordHeaderBytes,
                                   static_cast<int>(length))) {
          return absl::DataLossError(
              absl::StrCat("'", path, "': record ", index, " does not parse"));
        }
        OwnedSensorFrame frame;
        absl::Status converted =
            update.has_point_cloud()
                ? ToSensorFrame(update.point_cloud(), limits, &frame)
            : update.has_depth_image()
                ? ToSensorFrame(update.depth_image(), limits, &frame)
                : absl::InvalidArgumentError("no sensor data");
        absl::Status applied = converted;
        if (converted.ok()) {
          (*restored)->mutable_map().SetWindowOrigin(map::Index3(
              update.window_origin().x(), update.window_origin().y(),
              update.window_origin().z()));
          applied =
              (*restored)->UpdateMap(frame.frame(), update.stamp_s()).status();
        }
        if (!applied.ok()) {
          return absl::DataLossError(
              absl::StrCat("'", path, "': record ", index,
                           " does not replay: ", applied.message()));
        }
        offset += kRecordHeaderBytes + length;
        ++index;
      }
      if (last) {
        // Appends continue this log, after its last complete record.
        active_log = std::make_shared<LogFile>();
        active_log->path = path;
        active_log->size = offset;
        active_log->fd =
            ::open(path.c_str(), O_WRONLY | O_APPEND | O_CLOEXEC, 0644);
        if (active_log->fd < 0) return ErrnoError(errno, "cannot open", path);
        if (offset != bytes->size() &&
            (::ftruncate(active_log->fd, static_cast<off_t>(offset)) != 0 ||
             ::fdatasync(active_log->fd) != 0)) {
          return ErrnoError(errno, "cannot cut the torn record off", path);
        }
      }
    }
  }
  slot.committed_generation = snapshot.generation();
  {
    absl::MutexLock lock(&slot.log_mu);
    slot.log = std::move(active_log);  // null (old format): next append saves
    slot.needs_snapshot = false;
  }
  StoredVehicle vehicle;
  vehicle.vehicle_id = vehicle_id;
  vehicle.config = ToProto((*restored)->config());
  vehicle.session = *std::move(restored);
  return vehicle;
}

absl::StatusOr<std::vector<StoredVehicle>> VehicleStore::LoadAll(
    const session::SessionConfig& defaults,
    std::vector<std::string>* warnings) {
  std::vector<std::string> ids;
  std::error_code ec;
  for (fs::directory_iterator it(vehicles_dir_, ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::error_code type_ec;
    if (!IsValidStoredVehicleId(name) || !it->is_directory(type_ec)) continue;
    ids.push_back(name);
  }
  if (ec) return ErrnoError(ec.value(), "cannot list", vehicles_dir_);
  std::sort(ids.begin(), ids.end());

  std::vector<StoredVehicle> vehicles;
  for (const std::string& id : ids) {
    const std::shared_ptr<VehicleSlot> slot = Slot(id);
    absl::MutexLock lock(&slot->mu);  // no Write/Remove of it meanwhile
    absl::StatusOr<StoredVehicle> vehicle =
        LoadOneOrLetGo(id, defaults, *slot, warnings);
    if (vehicle.ok()) {
      vehicles.push_back(*std::move(vehicle));
    } else if (warnings != nullptr) {
      warnings->push_back(absl::StrCat(
          "vehicle '", id,
          "' skipped: ", absl::StatusCodeToString(vehicle.status().code()),
          ": ", vehicle.status().message()));
    }
  }
  return vehicles;
}

absl::Status VehicleStore::AcquireLeaseLocked(const std::string& vehicle_id,
                                              VehicleSlot& slot) {
  if (slot.lease_fd >= 0) return absl::OkStatus();
  const std::string dir = VehicleDir(vehicle_id);
  const std::string path = JoinPath(dir, kLeaseFileName);
  for (int attempt = 0; attempt < 3; ++attempt) {
    if (absl::Status s = MakeDir(dir, vehicles_dir_); !s.ok()) return s;
    const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd < 0) return ErrnoError(errno, "cannot open", path);
    if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
      const int error_number = errno;
      std::string holder(256, '\0');
      const ssize_t n = ::pread(fd, holder.data(), holder.size(), 0);
      holder.resize(n > 0 ? static_cast<size_t>(n) : 0);
      while (!holder.empty() &&
             (holder.back() == '\n' || holder.back() == '\0')) {
        holder.pop_back();
      }
      ::close(fd);
      if (error_number != EWOULDBLOCK) {
        return ErrnoError(error_number, "cannot lock", path);
      }
      return absl::UnavailableError(absl::StrCat(
          "vehicle '", vehicle_id, "' is held by replica '",
          holder.empty() ? "(unknown)" : holder, "' ('", path,
          "' is locked); it moves here when that replica releases it or "
          "dies"));
    }
    // The file locked must still be the one at the path (a removal by
    // another store may have renamed the directory meanwhile).
    struct stat by_fd, by_path;
    if (::fstat(fd, &by_fd) != 0 || ::stat(path.c_str(), &by_path) != 0 ||
        by_fd.st_ino != by_path.st_ino || by_fd.st_dev != by_path.st_dev) {
      ::close(fd);
      continue;
    }
    const std::string content = absl::StrCat(options_.holder, "\n");
    if (::ftruncate(fd, 0) != 0 ||
        ::pwrite(fd, content.data(), content.size(), 0) !=
            static_cast<ssize_t>(content.size())) {
      // The lock is what counts; the name is for people.
    }
    slot.lease_fd = fd;
    return absl::OkStatus();
  }
  return absl::UnavailableError(absl::StrCat(
      "vehicle '", vehicle_id, "': '", path,
      "' keeps changing (removed and created concurrently); try again"));
}

absl::Status VehicleStore::AcquireLease(const std::string& vehicle_id) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  return AcquireLeaseLocked(vehicle_id, *slot);
}

bool VehicleStore::HoldsLease(const std::string& vehicle_id) {
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  return slot->lease_fd >= 0;
}

void VehicleStore::ReleaseLease(const std::string& vehicle_id) {
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  {
    absl::MutexLock log_lock(&slot->log_mu);
    if (slot->log != nullptr && slot->log->unsynced) {
      ::fdatasync(slot->log->fd);
    }
    slot->log.reset();
    slot->needs_snapshot = false;
  }
  slot->committed_generation = 0;
  if (slot->lease_fd >= 0) ::close(slot->lease_fd);
  slot->lease_fd = -1;
}

bool VehicleStore::IsStored(const std::string& vehicle_id) const {
  if (!IsValidStoredVehicleId(vehicle_id)) return false;
  struct stat st;
  return ::stat(JoinPath(VehicleDir(vehicle_id), kStateFileName).c_str(),
                &st) == 0;
}

absl::StatusOr<StoredVehicle> VehicleStore::Load(
    const std::string& vehicle_id, const session::SessionConfig& defaults,
    std::vector<std::string>* warnings) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  return LoadOneOrLetGo(vehicle_id, defaults, *slot, warnings);
}

absl::StatusOr<StoredVehicle> VehicleStore::LoadOneOrLetGo(
    const std::string& vehicle_id, const session::SessionConfig& defaults,
    VehicleSlot& slot, std::vector<std::string>* warnings) {
  const bool held = slot.lease_fd >= 0;
  absl::StatusOr<StoredVehicle> vehicle =
      LoadOne(vehicle_id, defaults, slot, warnings);
  if (!vehicle.ok() && !held && slot.lease_fd >= 0) {
    // Not loaded: not held either (another store may try).
    ::close(slot.lease_fd);
    slot.lease_fd = -1;
  }
  return vehicle;
}

void VehicleStore::MarkForSnapshot(const std::string& vehicle_id) {
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->log_mu);
  slot->needs_snapshot = true;
}

absl::Status VehicleStore::AppendMapUpdate(
    const std::string& vehicle_id, session::VehicleSession& session,
    double stamp_s, const map::Index3& window_origin_before,
    const v1::PointCloud* point_cloud, const v1::DepthImage* depth_image) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  if ((point_cloud == nullptr) == (depth_image == nullptr)) {
    return absl::InvalidArgumentError(
        "AppendMapUpdate: exactly one of point_cloud and depth_image");
  }
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  auto not_durable = [&](const absl::Status& cause) {
    absl::MutexLock lock(&slot->log_mu);
    slot->needs_snapshot = true;
    return absl::UnavailableError(
        absl::StrCat("vehicle '", vehicle_id,
                     "': update applied but not durable: ", cause.message()));
  };
  bool snapshot_instead = false;
  {
    absl::MutexLock lock(&slot->log_mu);
    snapshot_instead = slot->log == nullptr || slot->needs_snapshot;
  }
  if (snapshot_instead) {
    // The session already holds the update: a snapshot makes it durable.
    absl::Status saved = Save(vehicle_id, session);
    if (!saved.ok()) return not_durable(saved);
    absl::MutexLock lock(&slot->log_mu);
    slot->needs_snapshot = false;
    return absl::OkStatus();
  }

  persist::MapUpdateRecord update;
  update.set_stamp_s(stamp_s);
  update.mutable_window_origin()->set_x(window_origin_before.x());
  update.mutable_window_origin()->set_y(window_origin_before.y());
  update.mutable_window_origin()->set_z(window_origin_before.z());
  if (point_cloud != nullptr) {
    *update.mutable_point_cloud() = *point_cloud;
  } else {
    *update.mutable_depth_image() = *depth_image;
  }
  std::string framed(kRecordHeaderBytes, '\0');
  if (!update.AppendToString(&framed) ||
      framed.size() - kRecordHeaderBytes >
          std::numeric_limits<uint32_t>::max()) {
    return not_durable(absl::InternalError("cannot serialize the record"));
  }
  const absl::string_view payload =
      absl::string_view(framed).substr(kRecordHeaderBytes);
  PutLe(payload.size(), 4, &framed[0]);
  PutLe(Fnv1a64(payload), 8, &framed[4]);

  absl::MutexLock lock(&slot->log_mu);
  LogFile& log = *slot->log;
  if (const int error_number = WriteAll(log.fd, framed); error_number != 0) {
    // Cut a partial record off, so later records are not behind it.
    if (::ftruncate(log.fd, static_cast<off_t>(log.size)) != 0) {
      // The log ends torn: the snapshot the mark forces replaces it.
    }
    slot->needs_snapshot = true;
    return absl::UnavailableError(absl::StrCat(
        "vehicle '", vehicle_id, "': update applied but not durable: ",
        ErrnoError(error_number, "cannot append to", log.path).message()));
  }
  log.size += framed.size();
  if (options_.durability == Durability::kEveryCall) {
    log_syncs_.fetch_add(1);
    if (::fdatasync(log.fd) != 0) {
      const int error_number = errno;
      slot->needs_snapshot = true;
      return absl::UnavailableError(absl::StrCat(
          "vehicle '", vehicle_id, "': update applied but not durable: ",
          ErrnoError(error_number, "cannot fdatasync", log.path).message()));
    }
  } else {
    log.unsynced = true;
  }
  return absl::OkStatus();
}

absl::Status VehicleStore::Remove(const std::string& vehicle_id) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  ++slot->removals;  // records captured before now are stale
  slot->committed_generation = 0;
  // Held through the removal (so no other store loads it meanwhile), then
  // released: the file goes with the directory.
  struct LeaseCloser {
    VehicleSlot* slot;
    ~LeaseCloser() ABSL_NO_THREAD_SAFETY_ANALYSIS {
      if (slot->lease_fd >= 0) ::close(slot->lease_fd);
      slot->lease_fd = -1;
    }
  } lease_closer{slot.get()};
  {
    absl::MutexLock log_lock(&slot->log_mu);
    slot->log.reset();  // closes it; a new vehicle of this id starts over
    slot->needs_snapshot = false;
  }
  const std::string dir = VehicleDir(vehicle_id);
  struct stat st;
  if (::lstat(dir.c_str(), &st) != 0) {
    if (errno == ENOENT) return absl::OkStatus();
    return ErrnoError(errno, "cannot stat", dir);
  }
  const std::string removing = absl::StrCat(dir, kRemovingSuffix);
  std::error_code ec;
  fs::remove_all(removing, ec);  // an earlier interrupted removal
  if (ec) return ErrnoError(ec.value(), "cannot remove", removing);
  if (::rename(dir.c_str(), removing.c_str()) != 0) {
    return ErrnoError(errno, "cannot rename", dir);
  }
  if (absl::Status s = FsyncDir(vehicles_dir_); !s.ok()) return s;
  fs::remove_all(removing, ec);
  if (ec) {
    // The vehicle is gone (LoadAll ignores the name); Open retries.
    return ErrnoError(ec.value(), "removed, but cannot delete", removing);
  }
  return absl::OkStatus();
}

}  // namespace blindspot::server
