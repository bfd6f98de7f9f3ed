#include "core/occlusion/occlusion_config.h"

#include <cmath>
#include <initializer_list>
#include <utility>

#include "absl/strings/str_cat.h"

namespace blindspot::occlusion {

absl::Status ValidateOcclusionConfig(const OcclusionConfig& c) {
  using Field = std::pair<double, const char*>;
  for (const Field& f : std::initializer_list<Field>{
           {c.sensor_range_m, "sensor_range_m"},
           {c.sensor_hfov_deg, "sensor_hfov_deg"},
           {c.sensor_vfov_deg, "sensor_vfov_deg"},
           {c.curvature_threshold_per_m, "curvature_threshold_per_m"},
           {c.cosine_distance_threshold, "cosine_distance_threshold"},
           {c.size_ratio_threshold, "size_ratio_threshold"},
           {c.min_visibility_distance_m, "min_visibility_distance_m"},
           {c.arc_sampling_dt_s, "arc_sampling_dt_s"},
           {c.max_candidate_length_m, "max_candidate_length_m"},
           {c.sampling_length_scale, "sampling_length_scale"},
           {c.duration_scale, "duration_scale"},
           {c.evaluation_dt_s, "evaluation_dt_s"},
           {c.max_accel_mps2, "max_accel_mps2"},
           {c.max_speed_mps, "max_speed_mps"},
           {c.max_altitude_m, "max_altitude_m"}}) {
    if (!(f.first > 0.0) || !std::isfinite(f.first)) {
      return absl::InvalidArgumentError(
          absl::StrCat(f.second, " must be finite and > 0, got ", f.first));
    }
  }
  for (const Field& f : std::initializer_list<Field>{
           {c.partial_lambda1, "partial_lambda1"},
           {c.partial_lambda2, "partial_lambda2"},
           {c.full_lambda1, "full_lambda1"},
           {c.full_lambda2, "full_lambda2"},
           {c.t_m_s, "t_m_s"},
           {c.t_q_s, "t_q_s"},
           {c.partial_w_t, "partial_w_t"},
           {c.partial_w_g, "partial_w_g"},
           {c.partial_w_s, "partial_w_s"},
           {c.full_w_t, "full_w_t"},
           {c.full_w_e, "full_w_e"},
           {c.full_w_s, "full_w_s"},
           {c.half_angle_horizontal_deg, "half_angle_horizontal_deg"},
           {c.half_angle_vertical_deg, "half_angle_vertical_deg"}}) {
    if (!(f.first >= 0.0) || !std::isfinite(f.first)) {
      return absl::InvalidArgumentError(
          absl::StrCat(f.second, " must be finite and >= 0, got ", f.first));
    }
  }
  if (c.partial_lambda1 + c.partial_lambda2 <= 0.0) {
    return absl::InvalidArgumentError(
        "partial_lambda1 + partial_lambda2 must be > 0");
  }
  if (c.full_lambda1 + c.full_lambda2 <= 0.0) {
    return absl::InvalidArgumentError(
        "full_lambda1 + full_lambda2 must be > 0");
  }
  if (c.candidates_horizontal < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "candidates_horizontal must be >= 1, got ", c.candidates_horizontal));
  }
  if (c.max_failed_connectors < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "max_failed_connectors must be >= 1, got ", c.max_failed_connectors));
  }
  if (c.candidates_vertical < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "candidates_vertical must be >= 1, got ", c.candidates_vertical));
  }
  if (c.half_angle_horizontal_deg >= 180.0) {
    return absl::InvalidArgumentError(
        "half_angle_horizontal_deg must be < 180");
  }
  if (c.half_angle_vertical_deg >= 90.0) {
    return absl::InvalidArgumentError("half_angle_vertical_deg must be < 90");
  }
  if (c.sensor_hfov_deg >= 180.0 || c.sensor_vfov_deg >= 180.0) {
    return absl::InvalidArgumentError(
        "sensor_hfov_deg and sensor_vfov_deg must be < 180");
  }
  return absl::OkStatus();
}

}  // namespace blindspot::occlusion
