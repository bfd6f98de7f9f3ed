// VehicleStore: the durable state of every vehicle in a data directory, so
// that a restarted server brings its vehicles back with their maps, active
// trajectories and counters.
//
// Layout (one directory per vehicle):
//   <data_dir>/vehicles/<vehicle_id>/LEASE   flock'ed by the store holding it
//   <data_dir>/vehicles/<vehicle_id>/state.pb
//   <data_dir>/vehicles/<vehicle_id>/config.<generation>.json
//   <data_dir>/vehicles/<vehicle_id>/map.<generation>.ot
//   <data_dir>/vehicles/<vehicle_id>/log.<generation>.wal
// config.*.json is the effective v1::VehicleConfig as protobuf JSON (every
// field set); map.*.ot is the OctoMap full-probability map of record (exact
// log-odds; octovis opens it; stores written before the log used map.*.bt,
// which still load); state.pb (server/persist.proto) is the commit record:
// the session snapshot, the window position, the name, size and FNV-1a 64
// checksum of the two data files it belongs with, and the name of the
// update log it continues with.
//
// Update log (durability): every map update the session accepted after the
// snapshot is appended (AppendMapUpdate) to log.<generation>.wal before the
// server replies, as a record [u32 length][u64 FNV-1a 64 of the payload]
// [payload: a persist::MapUpdateRecord: stamp, window origin before the
// update, and the v1.PointCloud or v1.DepthImage as received], little
// endian. Durability::kEveryCall fdatasyncs each record before the append
// returns (survives a crash of the machine); kBatched only write()s it (it
// survives a crash of the process, kill -9 included: the kernel holds the
// page cache) and a flusher thread fdatasyncs every batch interval (a power
// or kernel failure may lose the acknowledged updates of up to one
// interval). Each save (Capture) starts a new log generation and the
// snapshot it writes names it; Write removes the older logs after the new
// state.pb is in place. Loading restores the snapshot, then replays, in
// order, every complete record of the named log and of every later log
// generation present (a crash between Capture and the commit leaves two)
// through VehicleSession::UpdateMap with the same stamps and window
// origins, so the map equals the live one cell by cell (log-odds
// included). A torn last record (a crash mid-append) is ignored with a
// warning and cut off; a bad record before the end is DataLoss for that
// vehicle (skipped, named). Only map updates are logged: planning state
// (the active trajectory of a Step, candidates) comes back as of the last
// snapshot.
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
// have. Not kept: the decision history. The map keeps every cell's exact
// log-odds (.ot) and continues its revision (AdvanceRevision; a map of
// revision 0, never changed, comes back empty at 0). Stores written before
// the update log hold a .bt map: its cells come back at the clamped
// log-odds of their state.
//
// Usage (server):
//   absl::StatusOr<std::unique_ptr<VehicleStore>> store =
//       VehicleStore::Open(flags.data_dir, store_options);
//   // A call for a vehicle not in memory: load it (takes its lease).
//   std::vector<std::string> warnings;
//   absl::StatusOr<StoredVehicle> v =
//       (*store)->Load(id, defaults, &warnings);   // log each warning
//   if (v.ok()) registry.Add(v->vehicle_id, ...);
//
//   // UpdateMap, under the vehicle's lock, after the session accepted it:
//   status = store->AppendMapUpdate(id, session, stamp, origin_before,
//                                   &request.point_cloud(), nullptr);
//
//   // Giving the vehicle up (idle): save, then release.
//   store->Save(id, session); store->ReleaseLease(id);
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

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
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
  uint64_t generation_ = 0;            // chosen by Capture
};

// When an appended update log record is on stable storage (persistence.h).
enum class Durability {
  kEveryCall,  // fdatasync before AppendMapUpdate returns
  kBatched,    // write() before it returns; fdatasync every batch interval
};

struct StoreOptions {
  Durability durability = Durability::kEveryCall;
  // kBatched: the flusher's interval (> 0).
  absl::Duration batch_interval = absl::Milliseconds(20);
  // Written into the LEASE files this store holds (names the holder in
  // the errors of other stores). Empty: "<hostname>:<pid>".
  std::string holder;
};

class VehicleStore {
 public:
  // Opens (creating it and <data_dir>/vehicles when missing) the data
  // directory. Several stores (replicas, on any shared filesystem with
  // flock, e.g. a Kubernetes ReadWriteMany volume) may open one directory:
  // each vehicle is read and written only under its lease (AcquireLease).
  // Finishes removals a crash interrupted. InvalidArgument for an empty
  // path; the errno's status naming the path when a directory cannot be
  // created or is not writable.
  static absl::StatusOr<std::unique_ptr<VehicleStore>> Open(
      const std::string& data_dir);
  static absl::StatusOr<std::unique_ptr<VehicleStore>> Open(
      const std::string& data_dir, const StoreOptions& options);
  ~VehicleStore();

  VehicleStore(const VehicleStore&) = delete;
  VehicleStore& operator=(const VehicleStore&) = delete;

  const std::string& data_dir() const { return data_dir_; }
  // <data_dir>/vehicles/<vehicle_id> (whether or not it exists).
  std::string VehicleDir(const std::string& vehicle_id) const;

  // Copies what a save needs out of the session: its effective config
  // (ToProto(session.config())), its map as .ot bytes (syncing the window
  // into the octree first, hence non-const) and its snapshot, and starts
  // the vehicle's next update log generation (an empty file, created and
  // its directory fsync'ed: the updates after the capture go there). Cost:
  // a pass over the octree, memory about the size of the .ot, two small
  // file operations.
  // Precondition: the caller holds the vehicle's exclusive lock.
  // InvalidArgument naming "vehicle_id" for an id that is not 1-128
  // characters of [A-Za-z0-9._-], or is "." or "..".
  absl::StatusOr<VehicleRecord> Capture(const std::string& vehicle_id,
                                        session::VehicleSession& session);

  // Writes a captured record as the vehicle's new state (see the header
  // comment for the order and the guarantees); on return OK it is durable
  // (or superseded: a record captured later is already in place, and
  // nothing is written).
  // Aborted when Remove(vehicle_id) ran after the record was captured (the
  // vehicle was deleted: nothing is written, so a deleted vehicle does not
  // come back). On an I/O error the previous state stays intact and the
  // status names the file.
  absl::Status Write(const VehicleRecord& record);

  // Capture + Write, for callers that hold the vehicle's lock anyway
  // (Shutdown, tests).
  absl::Status Save(const std::string& vehicle_id,
                    session::VehicleSession& session);

  // Makes one map update the session has just accepted durable (see the
  // header comment): appends a record of `point_cloud` or `depth_image`
  // (exactly one non-null), `stamp_s` and `window_origin_before` (the map
  // window's origin before the update) to the vehicle's log. When the
  // vehicle has no log yet in this store (never saved or loaded here) or
  // was marked by MarkForSnapshot or a failed append, writes a full
  // snapshot instead (Save: the session already holds the update). On
  // failure the update stays applied in memory, the vehicle is marked for a
  // snapshot at its next append, and the status is Unavailable "update
  // applied but not durable: <cause>". Cost: a write() of the frame's
  // bytes, plus an fdatasync with kEveryCall. Precondition: the caller
  // holds the vehicle's exclusive lock (as for Capture).
  absl::Status AppendMapUpdate(const std::string& vehicle_id,
                               session::VehicleSession& session, double stamp_s,
                               const map::Index3& window_origin_before,
                               const v1::PointCloud* point_cloud,
                               const v1::DepthImage* depth_image);

  // The next AppendMapUpdate of the vehicle writes a full snapshot instead
  // of a record: for changes the log cannot replay (ImportMap, a new
  // config). Until then a crash brings back the state before that change
  // (plus the logged updates before it), never a mix.
  void MarkForSnapshot(const std::string& vehicle_id);

  // Leases: <data_dir>/vehicles/<id>/LEASE held with flock(LOCK_EX |
  // LOCK_NB) on an open file for as long as this store holds the vehicle
  // (the kernel releases it when the process dies, SIGKILL included); its
  // content names the holder (StoreOptions::holder). Capture, Load and
  // AppendMapUpdate take it when not held; Write refuses (Aborted) a record
  // whose lease was released after its capture. A lock held by another
  // store (another process, or another store object in this one) is
  // Unavailable naming the holder. Remove releases it with the directory.
  absl::Status AcquireLease(const std::string& vehicle_id);
  bool HoldsLease(const std::string& vehicle_id);
  // Gives the vehicle up: flushes and closes its log, closes the lease (a
  // no-op when not held). Save first: what is not saved or logged is lost
  // to the next holder.
  void ReleaseLease(const std::string& vehicle_id);
  // Whether the vehicle has a committed state (state.pb) in the directory,
  // whoever holds it. One stat.
  bool IsStored(const std::string& vehicle_id) const;

  // fdatasyncs of update logs so far (every append with kEveryCall; the
  // flusher's with kBatched), for metrics and tests.
  uint64_t log_syncs() const { return log_syncs_.load(); }

  // Loads one vehicle as LoadAll does (snapshot + log replay), taking its
  // lease first (Unavailable naming the holder when another store has
  // it); warnings (a torn log tail) are appended to *warnings (may be
  // null). NotFound when it has no complete state (nothing is created
  // then). The vehicle's log continues from there.
  absl::StatusOr<StoredVehicle> Load(const std::string& vehicle_id,
                                     const session::SessionConfig& defaults,
                                     std::vector<std::string>* warnings);

  // Every complete vehicle directory, sorted by vehicle id, each restored
  // with ToSessionConfig(config, defaults) (defaults fill fields a config
  // file lacks) and VehicleSession::Restore. A directory that cannot be
  // restored (no or damaged state.pb, a data file missing or not matching
  // its size and checksum, a config or map that does not parse, a newer
  // format version) is skipped and a warning naming the vehicle id, the
  // file and the reason is appended to *warnings (which may be null); its
  // files are left as they are. Names that are not valid vehicle ids are
  // ignored; so is (with a warning naming the holder) a vehicle whose lease
  // another store holds. Takes the lease of every vehicle it loads.
  // Errors only when <data_dir>/vehicles cannot be listed.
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
  // An open update log (closed on destruction).
  struct LogFile {
    ~LogFile();
    int fd = -1;
    std::string path;
    uint64_t size = 0;      // bytes of complete records
    bool unsynced = false;  // kBatched: written since the last fdatasync
  };
  struct VehicleSlot {
    absl::Mutex mu;
    uint64_t removals ABSL_GUARDED_BY(mu) = 0;
    // The generation of the state.pb in place (0: none known).
    uint64_t committed_generation ABSL_GUARDED_BY(mu) = 0;
    // Below mu in the lock order; held only for a switch or an append.
    absl::Mutex log_mu ABSL_ACQUIRED_AFTER(mu);
    std::shared_ptr<LogFile> log ABSL_GUARDED_BY(log_mu);
    bool needs_snapshot ABSL_GUARDED_BY(log_mu) = false;
    // The highest generation a Capture chose.
    uint64_t last_generation ABSL_GUARDED_BY(log_mu) = 0;
    // The LEASE file's descriptor, flock'ed; -1 when not held.
    int lease_fd ABSL_GUARDED_BY(mu) = -1;
  };
  absl::Status AcquireLeaseLocked(const std::string& vehicle_id,
                                  VehicleSlot& slot)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(slot.mu);

  VehicleStore(std::string data_dir, int lock_fd, const StoreOptions& options);
  std::shared_ptr<VehicleSlot> Slot(const std::string& vehicle_id);
  absl::StatusOr<StoredVehicle> LoadOne(const std::string& vehicle_id,
                                        const session::SessionConfig& defaults,
                                        VehicleSlot& slot,
                                        std::vector<std::string>* warnings)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(slot.mu);
  // LoadOne, releasing the lease again when it took it and failed.
  absl::StatusOr<StoredVehicle> LoadOneOrLetGo(
      const std::string& vehicle_id, const session::SessionConfig& defaults,
      VehicleSlot& slot, std::vector<std::string>* warnings)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(slot.mu);
  void FlusherLoop();

  const std::string data_dir_;
  const std::string vehicles_dir_;
  const int lock_fd_;
  const StoreOptions options_;
  absl::Mutex mu_;
  absl::flat_hash_map<std::string, std::shared_ptr<VehicleSlot>> slots_
      ABSL_GUARDED_BY(mu_);
  bool stop_flusher_ ABSL_GUARDED_BY(mu_) = false;
  std::atomic<uint64_t> log_syncs_{0};
  std::thread flusher_;
};

// True when `vehicle_id` is a name the store accepts: 1-128 characters of
// [A-Za-z0-9._-], not "." nor "..".
bool IsValidStoredVehicleId(const std::string& vehicle_id);

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_PERSISTENCE_H_
