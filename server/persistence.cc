#include "server/persistence.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <filesystem>
#include <optional>
#include <system_error>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"
#include "google/protobuf/util/json_util.h"
#include "server/convert.h"

// The map is stored with OccupancyMap::ToBtBytes / FromBtBytes (bytes in
// memory: checksummed, and no file I/O under the vehicle's lock). The .bt
// format keeps one bit of state per leaf, read back at the clamping
// log-odds (persistence.h); OctoMap's full-probability .ot with
// OccupancyMap::FromTree would keep the log-odds, at several times the
// size and without octovis' .bt.
//
// The restored map continues the saved revision (AdvanceRevision), so
// clients never see it go backwards. A live candidate set's
// evaluated_revision is kept when the set was evaluated against the saved
// map, otherwise set to 0, which a loaded map (revision >= 1) never has, so
// the set is re-evaluated at the next decision exactly when the original's
// would have been.

namespace blindspot::server {
namespace {

namespace fs = std::filesystem;

constexpr uint32_t kFormatVersion = 1;
constexpr char kStateFileName[] = "state.pb";
constexpr char kTmpSuffix[] = ".tmp";
// Appended to a vehicle directory being removed. '~' is not a vehicle id
// character, so such a name is never a vehicle.
constexpr char kRemovingSuffix[] = "~removing";
constexpr char kProbeName[] = "~write-probe";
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
  for (absl::string_view prefix : {"map.", "config."}) {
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
  return absl::StrCat("map.", generation, ".bt");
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
    out.active = std::move(active);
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
void RemoveStaleFiles(const std::string& dir,
                      const std::vector<std::string>& keep) {
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!IsStoreFile(name)) continue;
    if (std::find(keep.begin(), keep.end(), name) != keep.end()) continue;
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

VehicleStore::VehicleStore(std::string data_dir, int lock_fd)
    : data_dir_(std::move(data_dir)),
      vehicles_dir_(JoinPath(data_dir_, "vehicles")),
      lock_fd_(lock_fd) {}

VehicleStore::~VehicleStore() {
  if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
}

absl::StatusOr<std::unique_ptr<VehicleStore>> VehicleStore::Open(
    const std::string& data_dir_in) {
  if (data_dir_in.empty()) {
    return absl::InvalidArgumentError("data_dir must not be empty");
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
  const std::string lock_path = JoinPath(data_dir, "LOCK");
  const int lock_fd =
      ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd < 0) return ErrnoError(errno, "cannot open", lock_path);
  if (::flock(lock_fd, LOCK_EX | LOCK_NB) != 0) {
    const int error_number = errno;
    ::close(lock_fd);
    if (error_number == EWOULDBLOCK) {
      return absl::FailedPreconditionError(
          absl::StrCat("data_dir '", data_dir, "' is in use: '", lock_path,
                       "' is locked by another store"));
    }
    return ErrnoError(error_number, "cannot lock", lock_path);
  }
  // From here the store owns lock_fd.
  std::unique_ptr<VehicleStore> store(new VehicleStore(data_dir, lock_fd));
  if (absl::Status s = MakeDir(store->vehicles_dir_, data_dir); !s.ok()) {
    return s;
  }
  // Writable: a probe file (the lock file may have existed already).
  const std::string probe = JoinPath(store->vehicles_dir_, kProbeName);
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

  absl::StatusOr<std::string> map_bt = session.mutable_map().ToBtBytes();
  if (!map_bt.ok()) {
    return Prefixed(map_bt.status(),
                    absl::StrCat("vehicle '", vehicle_id, "'"));
  }
  record.map_bt_ = *std::move(map_bt);

  record.snapshot_ = ToSnapshotProto(session.Snapshot());
  record.snapshot_.set_format_version(kFormatVersion);
  record.snapshot_.set_vehicle_id(vehicle_id);
  record.snapshot_.set_map_revision(session.map().revision());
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
  const std::string dir = VehicleDir(vehicle_id);
  if (absl::Status s = MakeDir(dir, vehicles_dir_); !s.ok()) return s;

  // A generation above every one present, so the committed files are never
  // overwritten before state.pb names the new ones.
  uint64_t generation = 1;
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

  // 3. The previous generation and any leftovers.
  RemoveStaleFiles(dir, {kStateFileName, config_name, map_name});
  return absl::OkStatus();
}

absl::Status VehicleStore::Save(const std::string& vehicle_id,
                                session::VehicleSession& session) {
  absl::StatusOr<VehicleRecord> record = Capture(vehicle_id, session);
  if (!record.ok()) return record.status();
  return Write(*record);
}

absl::StatusOr<StoredVehicle> VehicleStore::LoadOne(
    const std::string& vehicle_id, const session::SessionConfig& defaults) {
  const std::string dir = VehicleDir(vehicle_id);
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
  absl::StatusOr<map::OccupancyMap> map =
      map::OccupancyMap::FromBtBytes(*map_bytes, session_config->map);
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
    absl::StatusOr<StoredVehicle> vehicle = LoadOne(id, defaults);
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

absl::Status VehicleStore::Remove(const std::string& vehicle_id) {
  if (absl::Status s = CheckVehicleId(vehicle_id); !s.ok()) return s;
  const std::shared_ptr<VehicleSlot> slot = Slot(vehicle_id);
  absl::MutexLock lock(&slot->mu);
  ++slot->removals;  // records captured before now are stale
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
