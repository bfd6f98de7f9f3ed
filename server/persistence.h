// VehicleStore: the durable state of every vehicle in a data directory, so
// that a restarted server brings its vehicles back with their maps, active
// trajectories and counters.
//
// Layout (one directory per vehicle):
//   <data_dir>/LOCK                          held (flock) while a store is open
//   <data_dir>/vehicles/<vehicle_id>/state.pb
//   <data_dir>/vehicles/<vehicle_id>/config.<generation>.json
//   <data_dir>/vehicles/<vehicle_id>/map.<generation>.bt
// config.*.json is the effective v1::VehicleConfig as protobuf JSON (every
// field set); map.*.bt is the OctoMap binary map of record (octovis opens
// it); state.pb (server/persist.proto) is the commit record: the session
// snapshot, the window position, and the name, size and FNV-1a 64 checksum
// of the two data files it belongs with.
//
// Crash safety: every file is written under a temporary name in its
// directory, fsync'ed and renamed into place, and the directory fsync'ed. A
// save writes a new generation of data files beside the old ones, then
// replaces state.pb (the commit point), then deletes the old generation. A
// crash at any point therefore leaves the old complete state or the new one;
// leftovers (temporaries, an uncommitted generation) are ignored by LoadAll
// and cleaned by the next Save of that vehicle. A directory without a valid
// state.pb, or whose data files do not match it, is skipped with a warning.
//
// What comes back (VehicleSession::Snapshot / Restore): the config, the
// map (every cell's state, in the window and in the octree, and the window's
// position), the active trajectory bit for bit (segments, id, start stamp),
// the live candidate set, goal, stamps, counters and the next trajectory id;
// the next call on the restored session decides what the original's would
// have. Not kept: the decision history. Two known differences, both from
// the map format and API (see persistence.cc): the .bt format stores each
// cell as free or occupied, so a restored cell carries the clamped log-odds
// of its state (later fusion may flip a cell after a different number of
// hits or misses than the original would have), and the map revision
// restarts at 1 (it is recorded in state.pb, but OccupancyMap has no setter).
//
// Usage (server):
//   absl::StatusOr<std::unique_ptr<VehicleStore>> store =
//       VehicleStore::Open(flags.data_dir);
//   std::vector<std::string> warnings;
//   absl::StatusOr<std::vector<StoredVehicle>> vehicles =
//       (*store)->LoadAll(defaults, &warnings);   // log each warning
//   for (StoredVehicle& v : *vehicles) registry.Add(v.vehicle_id, ...);
//
//   // Saver thread, per changed vehicle: capture under the vehicle's lock
//   // (in-memory copy, no I/O), write without it.
//   absl::StatusOr<VehicleRecord> record;
//   { absl::MutexLock lock(&vehicle.mu);
//     record = store->Capture(id, *vehicle.session); }
//   if (record.ok()) status = store->Write(*record);
//
//   store->Remove(id);   // DeleteVehicle
//
// Thread safety: thread-safe. Calls for different vehicles run in parallel;
// Write and Remove of one vehicle are serialized inside the store. Capture
// reads and syncs the session's map, so the caller must hold the vehicle's
// exclusive lock around it (the session is thread-compatible).
#ifndef BLINDSPOT_SERVER_PERSISTENCE_H_
#define BLINDSPOT_SERVER_PERSISTENCE_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "blindspot/v1/types.pb.h"
#include "core/session/vehicle_session.h"
#include "server/persist.pb.h"

namespace blindspot::server {

// One vehicle as LoadAll brings it back.
struct StoredVehicle {
  std::string vehicle_id;
  // The effective config as saved (every field set); equals
  // ToProto(session->config()).
  v1::VehicleConfig config;
  std::unique_ptr<session::VehicleSession> session;
};

// Everything one save writes, copied out of a session (VehicleStore::Capture)
// so that the disk work runs without the vehicle's lock. Move-only value;
// its contents are the store's business.
class VehicleRecord {
 public:
  VehicleRecord(VehicleRecord&&) = default;
  VehicleRecord& operator=(VehicleRecord&&) = default;
  VehicleRecord(const VehicleRecord&) = delete;
  VehicleRecord& operator=(const VehicleRecord&) = delete;

  const std::string& vehicle_id() const { return snapshot_.vehicle_id(); }
  // Bytes the save will write (config + map + state), for metrics.
  uint64_t size_bytes() const;

 private:
  friend class VehicleStore;
  VehicleRecord() = default;

  std::string config_json_;
  std::string map_bt_;
  persist::VehicleSnapshot snapshot_;  // file names filled in by Write
  uint64_t removals_seen_ = 0;         // see VehicleStore::Write
};

class VehicleStore {
 public:
  // Opens (creating it and <data_dir>/vehicles when missing) the data
  // directory and takes an exclusive lock on <data_dir>/LOCK, so that two
  // servers never share one directory (FailedPrecondition naming the lock
  // file when another store holds it, in this process or another; the lock
  // is released when the store is destroyed). Finishes removals a crash
  // interrupted. InvalidArgument for an empty path; the errno's status
  // naming the path when a directory cannot be created or is not writable.
  static absl::StatusOr<std::unique_ptr<VehicleStore>> Open(
      const std::string& data_dir);
  ~VehicleStore();

  VehicleStore(const VehicleStore&) = delete;
  VehicleStore& operator=(const VehicleStore&) = delete;

  const std::string& data_dir() const { return data_dir_; }
  // <data_dir>/vehicles/<vehicle_id> (whether or not it exists).
  std::string VehicleDir(const std::string& vehicle_id) const;

  // Copies what a save needs out of the session: its effective config
  // (ToProto(session.config())), its map as .bt bytes (syncing the window
  // into the octree first, hence non-const) and its snapshot. No file is
  // touched. Cost: a pass over the octree, memory about the size of the .bt.
  // Precondition: the caller holds the vehicle's exclusive lock.
  // InvalidArgument naming "vehicle_id" for an id that is not 1-128
  // characters of [A-Za-z0-9._-], or is "." or "..".
  absl::StatusOr<VehicleRecord> Capture(const std::string& vehicle_id,
                                        session::VehicleSession& session);

  // Writes a captured record as the vehicle's new state (see the header
  // comment for the order and the guarantees); on return OK it is durable.
  // Aborted when Remove(vehicle_id) ran after the record was captured (the
  // vehicle was deleted: nothing is written, so a deleted vehicle does not
  // come back). On an I/O error the previous state stays intact and the
  // status names the file.
  absl::Status Write(const VehicleRecord& record);

  // Capture + Write, for callers that hold the vehicle's lock anyway
  // (Shutdown, tests).
  absl::Status Save(const std::string& vehicle_id,
                    session::VehicleSession& session);

  // Every complete vehicle directory, sorted by vehicle id, each restored
  // with ToSessionConfig(config, defaults) (defaults fill fields a config
  // file lacks) and VehicleSession::Restore. A directory that cannot be
  // restored (no or damaged state.pb, a data file missing or not matching
  // its size and checksum, a config or map that does not parse, a newer
  // format version) is skipped and a warning naming the vehicle id, the
  // file and the reason is appended to *warnings (which may be null); its
  // files are left as they are. Names that are not valid vehicle ids are
  // ignored. Errors only when <data_dir>/vehicles cannot be listed.
  // Cost: reads every file; a FromBtFile per vehicle.
  absl::StatusOr<std::vector<StoredVehicle>> LoadAll(
      const session::SessionConfig& defaults,
      std::vector<std::string>* warnings);

  // Deletes the vehicle's directory: renamed away first (atomically; Open
  // finishes a deletion a crash interrupted), then removed. OK when the
  // vehicle has no directory. A Write of a record captured before this
  // call returns Aborted; a record captured after it is written (so the
  // server must stop capturing a vehicle once DeleteVehicle has taken it out
  // of the registry). InvalidArgument for a bad id, as Capture.
  absl::Status Remove(const std::string& vehicle_id);

 private:
  // Per vehicle id ever used in this process (a few dozen bytes each):
  // serializes Write, Remove and the loading of that vehicle; counts
  // removals.
  struct VehicleSlot {
    absl::Mutex mu;
    uint64_t removals ABSL_GUARDED_BY(mu) = 0;
  };

  VehicleStore(std::string data_dir, int lock_fd);
  std::shared_ptr<VehicleSlot> Slot(const std::string& vehicle_id);
  absl::StatusOr<StoredVehicle> LoadOne(const std::string& vehicle_id,
                                        const session::SessionConfig& defaults);

  const std::string data_dir_;
  const std::string vehicles_dir_;
  const int lock_fd_;
  absl::Mutex mu_;
  absl::flat_hash_map<std::string, std::shared_ptr<VehicleSlot>> slots_
      ABSL_GUARDED_BY(mu_);
};

// True when `vehicle_id` is a name the store accepts: 1-128 characters of
// [A-Za-z0-9._-], not "." nor "..".
bool IsValidStoredVehicleId(const std::string& vehicle_id);

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_PERSISTENCE_H_
