#include "server/vehicle_registry.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"

namespace blindspot::server {

namespace {
constexpr size_t kMaxVehicleIdLength = 128;

bool IsIdChar(char c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') ||
         (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
}
}  // namespace

absl::Status ValidateVehicleId(absl::string_view id) {
  if (id.empty()) {
    return absl::InvalidArgumentError("vehicle_id is required");
  }
  if (id.size() > kMaxVehicleIdLength) {
    return absl::InvalidArgumentError(
        absl::StrCat("vehicle_id has ", id.size(), " characters; at most ",
                     kMaxVehicleIdLength, " are allowed"));
  }
  if (id == "." || id == "..") {
    // Valid characters, but a vehicle's id names its directory in data_dir.
    return absl::InvalidArgumentError(
        "vehicle_id '.' and '..' are reserved (they name directories)");
  }
  for (size_t i = 0; i < id.size(); ++i) {
    if (!IsIdChar(id[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("vehicle_id may contain only [A-Za-z0-9._-]; character ",
                       i, " is not one of them"));
    }
  }
  return absl::OkStatus();
}

VehicleEntry::VehicleEntry(std::string vehicle_id,
                           std::unique_ptr<session::VehicleSession> s,
                           WorkerPool* pool)
    : id(std::move(vehicle_id)),
      queue(std::make_shared<SerialQueue>(pool)),
      session(std::move(s)),
      last_call_ns(absl::GetCurrentTimeNanos()) {}

VehicleRegistry::VehicleRegistry(int max_vehicles)
    : max_vehicles_(max_vehicles) {}

absl::StatusOr<VehicleRegistry::Inserted> VehicleRegistry::Insert(
    std::shared_ptr<VehicleEntry> entry) {
  absl::MutexLock lock(&mu_);
  auto it = entries_.find(entry->id);
  if (it != entries_.end()) return Inserted{it->second, false};
  if (static_cast<int>(entries_.size()) >= max_vehicles_) {
    return absl::ResourceExhaustedError(
        absl::StrCat("the server holds ", entries_.size(),
                     " vehicles, its limit (max_vehicles ", max_vehicles_,
                     "): delete one first"));
  }
  const std::string id = entry->id;
  auto [pos, inserted] = entries_.emplace(id, std::move(entry));
  return Inserted{pos->second, inserted};
}

std::shared_ptr<VehicleEntry> VehicleRegistry::Find(
    absl::string_view vehicle_id) const {
  absl::MutexLock lock(&mu_);
  auto it = entries_.find(vehicle_id);
  return it == entries_.end() ? nullptr : it->second;
}

bool VehicleRegistry::Remove(const std::shared_ptr<VehicleEntry>& entry) {
  absl::MutexLock lock(&mu_);
  auto it = entries_.find(entry->id);
  if (it == entries_.end() || it->second != entry) return false;
  entries_.erase(it);
  return true;
}

std::vector<std::shared_ptr<VehicleEntry>> VehicleRegistry::All() const {
  std::vector<std::shared_ptr<VehicleEntry>> all;
  {
    absl::MutexLock lock(&mu_);
    all.reserve(entries_.size());
    for (const auto& [id, entry] : entries_) all.push_back(entry);
  }
  std::sort(all.begin(), all.end(),
            [](const auto& a, const auto& b) { return a->id < b->id; });
  return all;
}

int VehicleRegistry::size() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(entries_.size());
}

}  // namespace blindspot::server
