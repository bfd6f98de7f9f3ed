// VehicleRegistry: the vehicles a server holds, by vehicle_id. Each vehicle
// is a VehicleEntry owned by shared_ptr: a call that found the entry keeps
// it alive even when DeleteVehicle removes it meanwhile (it then sees
// `deleted` and answers NOT_FOUND instead of crashing).
//
// Locks (docs/DESIGN.md, "one vehicle, one lock"):
//  - The registry's map is under the registry's own mutex, held only for a
//    lookup, insert or removal (never while a session runs).
//  - Each entry's `mu` guards its session; it is held for one core call of
//    that vehicle. Entries never lock each other, so vehicles never wait on
//    each other.
//  - Each entry's `queue` runs the vehicle's calls one at a time on the
//    worker pool, in arrival order, so queued calls of a busy vehicle wait
//    in its queue instead of blocking workers on `mu`.
//
// Usage:
//   VehicleRegistry registry(/*max_vehicles=*/100);
//   auto entry = std::make_shared<VehicleEntry>("uav1", std::move(session),
//                                               &pool);
//   absl::StatusOr<VehicleRegistry::Inserted> r = registry.Insert(entry);
//   std::shared_ptr<VehicleEntry> found = registry.Find("uav1");
//   absl::MutexLock lock(&found->mu);
//   if (!found->deleted) found->session->...;
//
// Thread safety: VehicleRegistry is thread-safe. VehicleEntry's fields are
// guarded as annotated.
#ifndef BLINDSPOT_SERVER_VEHICLE_REGISTRY_H_
#define BLINDSPOT_SERVER_VEHICLE_REGISTRY_H_

#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "core/session/vehicle_session.h"
#include "server/worker_pool.h"

namespace blindspot::server {

// INVALID_ARGUMENT "vehicle_id ..." unless `id` is 1-128 characters of
// [A-Za-z0-9._-] other than "." and ".." (which would name directories in
// a data_dir).
absl::Status ValidateVehicleId(absl::string_view id);

struct VehicleEntry {
  // `session` must not be null; `pool` runs `queue` and must outlive it.
  VehicleEntry(std::string vehicle_id,
               std::unique_ptr<session::VehicleSession> session,
               WorkerPool* pool);

  const std::string id;
  // The vehicle's calls, one at a time (see the file comment).
  const std::shared_ptr<SerialQueue> queue;

  absl::Mutex mu;
  // Not null until the vehicle is deleted.
  std::unique_ptr<session::VehicleSession> session ABSL_GUARDED_BY(mu);
  // Set by DeleteVehicle (the entry is then out of the registry).
  bool deleted ABSL_GUARDED_BY(mu) = false;
  // Set when the server gave the vehicle up (saved, lease released, out of
  // the registry: idle release); a call that still holds the entry answers
  // UNAVAILABLE and the client's retry loads it again.
  bool released ABSL_GUARDED_BY(mu) = false;
  // When a call last resolved this vehicle (absl::GetCurrentTimeNanos),
  // for the idle release.
  std::atomic<int64_t> last_call_ns;
  // Bumped by calls that change what persistence keeps without changing
  // the map revision or the trajectory id (UpdateVehicleConfig, ImportMap,
  // whose map may restart the revision).
  uint64_t edits ABSL_GUARDED_BY(mu) = 0;

  // Persistence: the state a save captured, to skip unchanged vehicles.
  struct SaveMark {
    uint64_t map_revision = 0;
    uint64_t trajectory_id = 0;
    uint64_t edits = 0;
    bool operator==(const SaveMark& o) const {
      return map_revision == o.map_revision &&
             trajectory_id == o.trajectory_id && edits == o.edits;
    }
  };
  // The mark of the current state. Precondition: mu held, not deleted.
  SaveMark CurrentMark() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    return SaveMark{session->map().revision(), session->active_id(), edits};
  }
  // The mark of the last save (nullopt: never saved).
  std::optional<SaveMark> saved ABSL_GUARDED_BY(mu);
};

class VehicleRegistry {
 public:
  // max_vehicles >= 1: Insert beyond it is RESOURCE_EXHAUSTED.
  explicit VehicleRegistry(int max_vehicles);

  struct Inserted {
    std::shared_ptr<VehicleEntry> entry;  // the new one, or the existing one
    bool inserted = false;                // false: the id was taken
  };
  // Inserts `entry` unless its id is already taken (returns the existing
  // entry, inserted = false). RESOURCE_EXHAUSTED naming max_vehicles when
  // full. O(1).
  absl::StatusOr<Inserted> Insert(std::shared_ptr<VehicleEntry> entry);

  // The entry, or null. O(1).
  std::shared_ptr<VehicleEntry> Find(absl::string_view vehicle_id) const;

  // Removes `entry` if it is the one registered under its id (a vehicle
  // deleted and created again is a different entry). Whether it was.
  bool Remove(const std::shared_ptr<VehicleEntry>& entry);

  // Every entry, sorted by id. O(n log n).
  std::vector<std::shared_ptr<VehicleEntry>> All() const;

  int size() const;
  int max_vehicles() const { return max_vehicles_; }

 private:
  const int max_vehicles_;
  mutable absl::Mutex mu_;
  absl::flat_hash_map<std::string, std::shared_ptr<VehicleEntry>> entries_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_VEHICLE_REGISTRY_H_
