// SVG plots of simulated flights: what a person looks at first.
//
// Single run: top-down view of the world (obstacles), the known map at the
// end (occupied and unknown shaded), the flown path coloured by speed with
// a colour bar, and at every candidate generation the candidate fan with
// the chosen candidate highlighted and the class (partial/full) marked;
// start, goal, title and legend. Several runs (side-by-side mode): the same
// world with each planner's path overlaid in its own colour, the known map
// and fans of the first run only, and a legend with each run's outcome.
#ifndef BLINDSPOT_CORE_SIM_SVG_PLOT_H_
#define BLINDSPOT_CORE_SIM_SVG_PLOT_H_

#include <string>
#include <vector>

#include "blindspot/sim/v1/scenario.pb.h"
#include "core/sim/trial.h"
#include "core/sim/world.h"

namespace blindspot::sim {

struct PlotRun {
  std::string label;  // e.g. the planner mode
  const TrialResult* trial = nullptr;
};

// A complete SVG document. `runs` must not be empty.
std::string RenderSvg(const World& world, const v1::Scenario& scenario,
                      const std::vector<PlotRun>& runs);

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_SVG_PLOT_H_
