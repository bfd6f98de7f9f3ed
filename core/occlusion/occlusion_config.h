// Parameters of the occlusion-aware framework, docs/METHOD.md section 0, with
// the paper's defaults (choices the paper leaves open are marked *). Every
// threshold and weight of core/occlusion is a field here, never a literal.
#ifndef BLINDSPOT_CORE_OCCLUSION_OCCLUSION_CONFIG_H_
#define BLINDSPOT_CORE_OCCLUSION_OCCLUSION_CONFIG_H_

#include "absl/status/status.h"

namespace blindspot::occlusion {

struct OcclusionConfig {
  // --- Sensor
  // -----------------------------------------------------------------
  double sensor_range_m = 4.0;    // d_s, effective depth range
  double sensor_hfov_deg = 90.0;  // horizontal field of view
  double sensor_vfov_deg = 60.0;  // vertical field of view *

  // --- Detection (section 2)
  // -------------------------------------------------------
  double curvature_threshold_per_m = 0.25;  // K_t, partial occlusion
  double cosine_distance_threshold = 0.15;  // C_t, full occlusion (eq. 2)
  double size_ratio_threshold = 0.5;        // R_t, full occlusion (eq. 3)
  double min_visibility_distance_m = 0.5;   // phi_min *
  double arc_sampling_dt_s = 0.02;          // dt_s, walk and arc-length step

  // --- Candidate generation (section 3)
  // ---------------------------------------------
  double max_candidate_length_m = 3.0;      // r_max
  double sampling_length_scale = 0.9;       // omega_alpha (eq. 5)
  double duration_scale = 1.2;              // omega_d (eq. 10)
  double partial_lambda1 = 0.5;             // eq. 6, partial: toward p_ij
  double partial_lambda2 = 0.5;             // eq. 6, partial: toward p_goal
  double full_lambda1 = 0.8;                // eq. 6, full
  double full_lambda2 = 0.2;                // eq. 6, full
  double t_m_s = 0.02;                      // t_e = t_c + t_m
  double t_q_s = 0.02;                      // secondary cut t_c,ij - t_q
  int candidates_horizontal = 8;            // samples in psi *
  int candidates_vertical = 3;              // samples in phi *
  double half_angle_horizontal_deg = 45.0;  // theta_h *
  double half_angle_vertical_deg = 20.0;    // theta_v *

  // --- Switching (section 5)
  // ----------------------------------------------------------
  // A switch tries the candidates' connectors in order of preference; it
  // stops after this many connectors failed in the planner proper (any
  // failure but a rejected start, initial::IsStartRejection, which the
  // planner finds before it searches or optimizes) and falls back to the
  // initial planner's replan from the current state. Three is what
  // EGO-Planner spends on one failed replan (three initial guesses,
  // ego_replan_fsm.cpp 358-372) before it gives up on it. Bounds a switch's
  // compute (docs/ALGORITHM-NOTES.md, "Switching order") *.
  int max_failed_connectors = 3;

  // --- Evaluation (section 4)
  // ------------------------------------------------------------
  double evaluation_dt_s = 0.02;  // step between candidate samples *
  double partial_w_t = 0.5;       // eq. 11 safety
  double partial_w_g = 1.0;       // eq. 11 efficiency (goal distance)
  double partial_w_s = 0.5;       // eq. 11 smoothness
  double full_w_t = 1.0;          // eq. 14 safety
  double full_w_e = 0.5;          // eq. 14 efficiency (exploration)
  double full_w_s = 0.5;          // eq. 14 smoothness

  // --- Vehicle limits shared with the initial planner
  // --------------------------------------
  double max_accel_mps2 = 4.0;  // a_max (eq. 12, secondary braking test) *
  // Candidates whose velocity exceeds max_speed_mps or whose acceleration
  // exceeds max_accel_mps2 in an axis (the initial planner's per-axis
  // limits) are dropped at generation (docs/ALGORITHM-NOTES.md,
  // "Candidates within the limits").
  double max_speed_mps = 5.0;
  double max_altitude_m = 3.0;  // candidates above are dropped at generation
};

// InvalidArgument naming the first field out of range.
absl::Status ValidateOcclusionConfig(const OcclusionConfig& config);

}  // namespace blindspot::occlusion

#endif  // BLINDSPOT_CORE_OCCLUSION_OCCLUSION_CONFIG_H_
