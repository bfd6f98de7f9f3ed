#include "core/sim/planner_backend.h"

namespace blindspot::sim {

absl::Status PlannerBackend::SeedKnownWorld(const World&) {
  return absl::UnimplementedError(
      "known_world: this planner backend cannot seed its map with the world "
      "(only the in-process planner can; fly without --server)");
}

MapSlice SliceOf(const map::OccupancyMap& m, const Eigen::AlignedBox3d& bounds,
                 double z_m) {
  MapSlice slice;
  slice.z_m = z_m;
  slice.resolution_m = m.resolution();
  const map::Index3 lo = m.IndexOf(bounds.min());
  const map::Index3 hi = m.IndexOf(bounds.max());
  slice.origin_m =
      Eigen::Vector2d(lo.x() * m.resolution(), lo.y() * m.resolution());
  slice.nx = hi.x() - lo.x() + 1;
  slice.ny = hi.y() - lo.y() + 1;
  slice.states.resize(static_cast<size_t>(slice.nx) * slice.ny);
  const int kz = m.IndexOf(Eigen::Vector3d(0, 0, z_m)).z();
  for (int y = 0; y < slice.ny; ++y) {
    for (int x = 0; x < slice.nx; ++x) {
      slice.states[static_cast<size_t>(y) * slice.nx + x] =
          static_cast<uint8_t>(
              m.State(map::Index3(lo.x() + x, lo.y() + y, kz)));
    }
  }
  return slice;
}

}  // namespace blindspot::sim
