#include "core/sim/svg_plot.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <set>
#include <string>
#include <tuple>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"

namespace blindspot::sim {
namespace {

using occlusion::CandidateState;
using occlusion::OcclusionClass;

// ---------------------------------------------------------------------------
// Layout and style. Pixels unless named otherwise.

constexpr double kPxPerM = 50.0;           // preferred map scale
constexpr double kMaxMapWidthPx = 1400.0;  // larger worlds get a finer scale
constexpr double kMaxMapHeightPx = 1000.0;
constexpr double kMarginLeft = 56.0;    // room for the y tick labels
constexpr double kMarginBottom = 64.0;  // x tick labels and the scale bar
constexpr double kPanelGap = 28.0;      // map to the right-hand panel
constexpr double kPanelWidth = 330.0;   // colour bar, legend, figures
constexpr double kMarginRight = 16.0;
constexpr double kTitleTop = 26.0;    // baseline of the title
constexpr double kLineHeight = 17.0;  // subtitle lines
constexpr int kSubtitleChars = 150;   // wrap width of the description
constexpr int kMaxSubtitleLines = 3;
constexpr double kLegendRow = 19.0;  // height of one legend entry
constexpr double kSwatchWidth = 30.0;
constexpr double kColorBarHeight = 160.0;
constexpr double kColorBarWidth = 16.0;
constexpr double kVoxelSliceHalfHeightM = 0.3;  // voxels drawn near the slice
constexpr double kArrowLengthM = 1.0;           // v_exp arrow, drawn length

constexpr char kFont[] = "DejaVu Sans, Helvetica, Arial, sans-serif";
constexpr char kUnknownFill[] = "#e3e3e3";
constexpr char kOccupiedFill[] = "#3c3c3c";
constexpr char kObstacleFill[] = "#9c7a54";
constexpr char kObstacleStroke[] = "#5b4226";
constexpr char kPrimaryColor[] = "#2ca02c";
constexpr char kSecondaryColor[] = "#ff7f0e";
constexpr char kDroppedColor[] = "#8a8a8a";
constexpr char kLiveColor[] = "#5f8fbf";
constexpr char kChosenColor[] = "#00591e";
constexpr char kUnknownPointColor[] = "#000000";
constexpr char kExplorationColor[] = "#008b8b";
constexpr char kFailureColor[] = "#d62728";

// Colours of the overlaid runs (several-runs mode), in run order; chosen
// away from the fan colours (green, orange) so paths and fans stay apart.
constexpr std::array<const char*, 6> kRunColors = {
    "#1f5fd6", "#d62728", "#7b2fbe", "#111111", "#8c564b", "#17becf"};

// ---------------------------------------------------------------------------
// Formatting.

// Fixed-point number, two decimals; "-0.00" becomes "0.00" and non-finite
// values 0 so the document stays valid and byte-stable.
std::string Num(double v) {
  if (!std::isfinite(v)) v = 0.0;
  std::string s = absl::StrFormat("%.2f", v);
  if (s == "-0.00") s = "0.00";
  return s;
}

// Text and attribute values with the five XML special characters escaped.
std::string Escape(absl::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&apos;";
        break;
      default:
        // Control characters other than tab/newline are not allowed in XML.
        if (static_cast<unsigned char>(c) < 0x20 && c != '\t' && c != '\n') {
          out += ' ';
        } else {
          out += c;
        }
    }
  }
  return out;
}

// Greedy word wrap at `width` characters, at most `max_lines` lines (the
// last one cut with "...").
std::vector<std::string> Wrap(const std::string& text, int width,
                              int max_lines) {
  std::vector<std::string> lines;
  std::string line;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t end = text.find(' ', pos);
    if (end == std::string::npos) end = text.size();
    const std::string word = text.substr(pos, end - pos);
    pos = end + 1;
    if (word.empty()) continue;
    if (!line.empty() &&
        static_cast<int>(line.size() + 1 + word.size()) > width) {
      lines.push_back(line);
      line.clear();
    }
    if (!line.empty()) line += ' ';
    line += word;
  }
  if (!line.empty()) lines.push_back(line);
  if (static_cast<int>(lines.size()) > max_lines) {
    lines.resize(max_lines);
    lines.back() += " ...";
  }
  return lines;
}

// Speed colour map: blue (slow) through violet to red (fast); t in [0, 1].
std::string SpeedColor(double t) {
  static constexpr std::array<std::array<double, 3>, 5> kStops = {{
      {49, 54, 149},   // dark blue
      {69, 117, 220},  // blue
      {142, 90, 200},  // violet
      {224, 60, 120},  // pink-red
      {200, 0, 26},    // red
  }};
  if (!std::isfinite(t)) t = 0.0;
  t = std::clamp(t, 0.0, 1.0);
  const double s = t * (kStops.size() - 1);
  const int i =
      std::min(static_cast<int>(s), static_cast<int>(kStops.size()) - 2);
  const double u = s - i;
  std::array<int, 3> rgb{};
  for (int c = 0; c < 3; ++c) {
    rgb[c] = static_cast<int>(
        std::lround(kStops[i][c] + u * (kStops[i + 1][c] - kStops[i][c])));
  }
  return absl::StrFormat("#%02x%02x%02x", rgb[0], rgb[1], rgb[2]);
}

// "label: OUTCOME, 4.10 s, 15.20 m".
std::string RunSummary(const std::string& label, const TrialMetrics& m) {
  return absl::StrCat(label, ": ", OutcomeName(m.outcome), ", ",
                      Num(m.flight_time_s), " s, ", Num(m.trajectory_length_m),
                      " m");
}

// ---------------------------------------------------------------------------
// The map frame: world x-y (metres) to SVG pixels, y up.

struct Frame {
  double x_min_m = 0.0;
  double y_min_m = 0.0;
  double x_max_m = 1.0;
  double y_max_m = 1.0;
  double scale = kPxPerM;  // px per metre
  double left = kMarginLeft;
  double top = 0.0;

  double X(double x_m) const { return left + (x_m - x_min_m) * scale; }
  double Y(double y_m) const { return top + (y_max_m - y_m) * scale; }
  double width() const { return (x_max_m - x_min_m) * scale; }
  double height() const { return (y_max_m - y_min_m) * scale; }
  std::string XY(const Eigen::Vector3d& p) const {
    return absl::StrCat(Num(X(p.x())), ",", Num(Y(p.y())));
  }
};

Frame MakeFrame(const Eigen::AlignedBox3d& bounds, double top) {
  Frame f;
  f.x_min_m = bounds.min().x();
  f.y_min_m = bounds.min().y();
  f.x_max_m = bounds.max().x();
  f.y_max_m = bounds.max().y();
  if (!(f.x_max_m > f.x_min_m)) f.x_max_m = f.x_min_m + 1.0;
  if (!(f.y_max_m > f.y_min_m)) f.y_max_m = f.y_min_m + 1.0;
  const double w_m = f.x_max_m - f.x_min_m;
  const double h_m = f.y_max_m - f.y_min_m;
  f.scale = std::min({kPxPerM, kMaxMapWidthPx / w_m, kMaxMapHeightPx / h_m});
  f.top = top;
  return f;
}

// Grid and tick spacing: the smallest "nice" step at least ~45 px apart.
double TickStepM(double scale) {
  for (const double step : {0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0}) {
    if (step * scale >= 45.0) return step;
  }
  return 200.0;
}

// ---------------------------------------------------------------------------
// Small SVG element writers.

void AppendText(double x, double y, absl::string_view text,
                absl::string_view attrs, std::string* out) {
  absl::StrAppend(out, "<text x=\"", Num(x), "\" y=\"", Num(y), "\" ", attrs,
                  ">", Escape(text), "</text>\n");
}

// Text with a white halo under it, readable over paths and shading.
void AppendHaloText(double x, double y, absl::string_view text,
                    absl::string_view attrs, std::string* out) {
  AppendText(x, y, text,
             absl::StrCat(attrs,
                          " fill=\"#ffffff\" stroke=\"#ffffff\" "
                          "stroke-width=\"3\" stroke-linejoin=\"round\""),
             out);
  AppendText(x, y, text, attrs, out);
}

void AppendLine(double x1, double y1, double x2, double y2,
                absl::string_view attrs, std::string* out) {
  absl::StrAppend(out, "<line x1=\"", Num(x1), "\" y1=\"", Num(y1), "\" x2=\"",
                  Num(x2), "\" y2=\"", Num(y2), "\" ", attrs, "/>\n");
}

void AppendRect(double x, double y, double w, double h, absl::string_view attrs,
                std::string* out) {
  absl::StrAppend(out, "<rect x=\"", Num(x), "\" y=\"", Num(y), "\" width=\"",
                  Num(w), "\" height=\"", Num(h), "\"",
                  attrs.empty() ? "" : " ", attrs, "/>\n");
}

void AppendCircle(double cx, double cy, double r, absl::string_view attrs,
                  std::string* out) {
  absl::StrAppend(out, "<circle cx=\"", Num(cx), "\" cy=\"", Num(cy), "\" r=\"",
                  Num(r), "\" ", attrs, "/>\n");
}

// A cross of half-size `h` centred on (x, y).
void AppendCross(double x, double y, double h, absl::string_view attrs,
                 std::string* out) {
  AppendLine(x - h, y - h, x + h, y + h, attrs, out);
  AppendLine(x - h, y + h, x + h, y - h, attrs, out);
}

// A diamond (square on its corner) of half-diagonal r centred on (x, y).
void AppendDiamond(double x, double y, double r, absl::string_view attrs,
                   std::string* out) {
  absl::StrAppend(out, "<polygon points=\"", Num(x), ",", Num(y - r), " ",
                  Num(x + r), ",", Num(y), " ", Num(x), ",", Num(y + r), " ",
                  Num(x - r), ",", Num(y), "\" ", attrs, "/>\n");
}

// Five-pointed star centred on (x, y), outer radius r.
void AppendStar(double x, double y, double r, absl::string_view attrs,
                std::string* out) {
  std::string points;
  for (int k = 0; k < 10; ++k) {
    const double radius = (k % 2 == 0) ? r : 0.42 * r;
    const double a = -M_PI / 2.0 + k * M_PI / 5.0;
    absl::StrAppend(&points, k == 0 ? "" : " ", Num(x + radius * std::cos(a)),
                    ",", Num(y + radius * std::sin(a)));
  }
  absl::StrAppend(out, "<polygon points=\"", points, "\" ", attrs, "/>\n");
}

// Arrow from (x1, y1) to (x2, y2) in pixels, head of length `head`.
void AppendArrow(double x1, double y1, double x2, double y2, double head,
                 absl::string_view color, std::string* out) {
  const double dx = x2 - x1;
  const double dy = y2 - y1;
  const double len = std::hypot(dx, dy);
  if (len < 1e-9) return;
  const double ux = dx / len;
  const double uy = dy / len;
  const double bx = x2 - head * ux;  // base of the head
  const double by = y2 - head * uy;
  AppendLine(x1, y1, bx, by,
             absl::StrCat("stroke=\"", color, "\" stroke-width=\"2\""), out);
  absl::StrAppend(out, "<polygon points=\"", Num(x2), ",", Num(y2), " ",
                  Num(bx - 0.45 * head * uy), ",", Num(by + 0.45 * head * ux),
                  " ", Num(bx + 0.45 * head * uy), ",",
                  Num(by - 0.45 * head * ux), "\" fill=\"", color, "\"/>\n");
}

// ---------------------------------------------------------------------------
// Map layers.

// Light grid lines every TickStepM (inside the map clip).
void AppendGrid(const Frame& f, std::string* out) {
  const double step = TickStepM(f.scale);
  absl::StrAppend(out,
                  "<g id=\"grid\" stroke=\"#000000\" stroke-opacity=\"0.08\" "
                  "stroke-width=\"1\">\n");
  for (double x = std::ceil(f.x_min_m / step - 1e-9) * step;
       x <= f.x_max_m + 1e-9; x += step) {
    AppendLine(f.X(x), f.Y(f.y_min_m), f.X(x), f.Y(f.y_max_m), "", out);
  }
  for (double y = std::ceil(f.y_min_m / step - 1e-9) * step;
       y <= f.y_max_m + 1e-9; y += step) {
    AppendLine(f.X(f.x_min_m), f.Y(y), f.X(f.x_max_m), f.Y(y), "", out);
  }
  absl::StrAppend(out, "</g>\n");
}

// Tick label of a grid line: one decimal for half-metre steps.
std::string TickLabel(double v, double step) {
  std::string s =
      step < 1.0 ? absl::StrFormat("%.1f", v) : absl::StrFormat("%.0f", v);
  if (s == "-0" || s == "-0.0") s.erase(0, 1);
  return s;
}

// Tick labels along the bottom and left edges, and the scale bar.
void AppendTicksAndScale(const Frame& f, std::string* out) {
  const double step = TickStepM(f.scale);
  absl::StrAppend(out, "<g id=\"ticks\" font-size=\"10\" fill=\"#555555\">\n");
  for (double x = std::ceil(f.x_min_m / step - 1e-9) * step;
       x <= f.x_max_m + 1e-9; x += step) {
    AppendText(f.X(x), f.Y(f.y_min_m) + 13.0, TickLabel(x, step),
               "text-anchor=\"middle\"", out);
  }
  for (double y = std::ceil(f.y_min_m / step - 1e-9) * step;
       y <= f.y_max_m + 1e-9; y += step) {
    AppendText(f.X(f.x_min_m) - 5.0, f.Y(y) + 3.5, TickLabel(y, step),
               "text-anchor=\"end\"", out);
  }
  AppendText(f.X(f.x_max_m), f.Y(f.y_min_m) + 26.0, "x [m]",
             "text-anchor=\"end\"", out);
  AppendText(f.X(f.x_min_m) - 5.0, f.Y(f.y_max_m) - 6.0, "y [m]",
             "text-anchor=\"end\"", out);
  absl::StrAppend(out, "</g>\n");

  // Scale bar: 1 m, or one grid step when 1 m is too short to read.
  const double bar_m = f.scale >= 25.0 ? 1.0 : step;
  const double x0 = f.X(f.x_min_m);
  const double x1 = x0 + bar_m * f.scale;
  const double y = f.Y(f.y_min_m) + 44.0;
  absl::StrAppend(
      out, "<g id=\"scale-bar\" stroke=\"#000000\" stroke-width=\"2\">\n");
  AppendLine(x0, y, x1, y, "", out);
  AppendLine(x0, y - 5.0, x0, y + 5.0, "", out);
  AppendLine(x1, y - 5.0, x1, y + 5.0, "", out);
  absl::StrAppend(out, "</g>\n");
  AppendText(x1 + 8.0, y + 4.0, absl::StrCat(TickLabel(bar_m, bar_m), " m"),
             "font-size=\"12\"", out);
}

// The known map at the end: one <rect> per run of equal cells along x, for
// unknown (light) and occupied (dark) cells, clipped to the world bounds.
void AppendKnownMap(const Frame& f, const MapSlice& m, std::string* out) {
  if (m.nx <= 0 || m.ny <= 0 || !(m.resolution_m > 0.0) ||
      m.states.size() != static_cast<size_t>(m.nx) * m.ny) {
    return;
  }
  const std::array<std::pair<uint8_t, const char*>, 2> kLayers = {
      {{0, "unknown-cells"}, {2, "occupied-cells"}}};
  for (const auto& [state, id] : kLayers) {
    absl::StrAppend(out, "<g id=\"", id, "\" fill=\"",
                    state == 0 ? kUnknownFill : kOccupiedFill,
                    "\" shape-rendering=\"crispEdges\">\n");
    for (int j = 0; j < m.ny; ++j) {
      const uint8_t* row = &m.states[static_cast<size_t>(j) * m.nx];
      const double y0 =
          std::max(m.origin_m.y() + j * m.resolution_m, f.y_min_m);
      const double y1 =
          std::min(m.origin_m.y() + (j + 1) * m.resolution_m, f.y_max_m);
      if (y1 <= y0) continue;
      for (int i = 0; i < m.nx;) {
        if (row[i] != state) {
          ++i;
          continue;
        }
        int k = i;
        while (k < m.nx && row[k] == state) ++k;
        const double x0 =
            std::max(m.origin_m.x() + i * m.resolution_m, f.x_min_m);
        const double x1 =
            std::min(m.origin_m.x() + k * m.resolution_m, f.x_max_m);
        if (x1 > x0) {
          AppendRect(f.X(x0), f.Y(y1), (x1 - x0) * f.scale, (y1 - y0) * f.scale,
                     "", out);
        }
        i = k;
      }
    }
    absl::StrAppend(out, "</g>\n");
  }
}

// Footprints of the ground-truth voxels near the slice height, deduplicated
// over z and merged along x (millimetre keys, so the merge is exact).
std::vector<Eigen::AlignedBox2d> VoxelFootprints(const World& world,
                                                 double slice_z) {
  std::vector<Eigen::AlignedBox2d> merged;
  if (!world.has_voxels()) return merged;
  Eigen::Vector3d lo = world.bounds().min();
  Eigen::Vector3d hi = world.bounds().max();
  lo.z() = slice_z - kVoxelSliceHalfHeightM;
  hi.z() = slice_z + kVoxelSliceHalfHeightM;
  // (y_min, y_max, x_min, x_max) in mm, sorted so x-runs are adjacent.
  std::set<std::tuple<int64_t, int64_t, int64_t, int64_t>> keys;
  auto mm = [](double v) {
    return static_cast<int64_t>(std::llround(v * 1e3));
  };
  for (const Eigen::AlignedBox3d& b :
       world.VoxelBoxes(Eigen::AlignedBox3d(lo, hi))) {
    keys.insert(
        {mm(b.min().y()), mm(b.max().y()), mm(b.min().x()), mm(b.max().x())});
  }
  std::tuple<int64_t, int64_t, int64_t, int64_t> run{};
  bool open = false;
  auto flush = [&]() {
    if (!open) return;
    const auto& [y0, y1, x0, x1] = run;
    merged.emplace_back(Eigen::Vector2d(x0 * 1e-3, y0 * 1e-3),
                        Eigen::Vector2d(x1 * 1e-3, y1 * 1e-3));
  };
  for (const auto& key : keys) {
    const auto& [y0, y1, x0, x1] = key;
    if (open && std::get<0>(run) == y0 && std::get<1>(run) == y1 &&
        x0 <= std::get<3>(run)) {
      std::get<3>(run) = std::max(std::get<3>(run), x1);
      continue;
    }
    flush();
    run = key;
    open = true;
  }
  flush();
  return merged;
}

// The world's obstacles: boxes crossing the slice height filled and
// outlined, the others (e.g. above or below the flight) dashed outlines;
// ground-truth voxels near the slice as filled rects.
void AppendObstacles(const Frame& f, const World& world, double slice_z,
                     std::string* out) {
  absl::StrAppend(out, "<g id=\"obstacles\">\n");
  for (const Eigen::AlignedBox3d& b : world.boxes()) {
    const double x0 = std::max(b.min().x(), f.x_min_m);
    const double x1 = std::min(b.max().x(), f.x_max_m);
    const double y0 = std::max(b.min().y(), f.y_min_m);
    const double y1 = std::min(b.max().y(), f.y_max_m);
    if (x1 < x0 || y1 < y0) continue;
    const bool in_slice = b.min().z() <= slice_z && slice_z <= b.max().z();
    const std::string style =
        in_slice
            ? absl::StrCat("fill=\"", kObstacleFill,
                           "\" fill-opacity=\"0.35\" stroke=\"",
                           kObstacleStroke, "\" stroke-width=\"1.5\"")
            : absl::StrCat("fill=\"none\" stroke=\"", kObstacleStroke,
                           "\" stroke-width=\"1\" stroke-dasharray=\"3,3\"");
    AppendRect(f.X(x0), f.Y(y1), (x1 - x0) * f.scale, (y1 - y0) * f.scale,
               absl::StrCat("class=\"obstacle\" ", style), out);
  }
  const std::vector<Eigen::AlignedBox2d> voxels =
      VoxelFootprints(world, slice_z);
  if (!voxels.empty()) {
    absl::StrAppend(
        out, "<g id=\"voxels\" fill=\"", kObstacleStroke,
        "\" fill-opacity=\"0.6\" shape-rendering=\"crispEdges\">\n");
    for (const Eigen::AlignedBox2d& v : voxels) {
      AppendRect(f.X(v.min().x()), f.Y(v.max().y()), v.sizes().x() * f.scale,
                 v.sizes().y() * f.scale, "", out);
    }
    absl::StrAppend(out, "</g>\n");
  }
  absl::StrAppend(out, "</g>\n");
}

// ---------------------------------------------------------------------------
// Candidate fans.

CandidateState StateOf(const FanSnapshot& fan, size_t k) {
  return k < fan.states.size() ? fan.states[k] : CandidateState::kLive;
}

// Style of one candidate polyline by state; `fade` scales the opacity.
std::string CandidateStyle(CandidateState s, double fade) {
  const char* color = kLiveColor;
  const char* name = "live";
  double width = 1.1;
  double opacity = 0.7;
  const char* dash = "";
  switch (s) {
    case CandidateState::kPrimary:
      color = kPrimaryColor, name = "primary", opacity = 0.8;
      break;
    case CandidateState::kSecondary:
      color = kSecondaryColor, name = "secondary", opacity = 0.8;
      break;
    case CandidateState::kDropped:
      color = kDroppedColor, name = "dropped", width = 0.9, opacity = 0.55;
      dash = " stroke-dasharray=\"4,3\"";
      break;
    case CandidateState::kLive:
      break;
  }
  return absl::StrCat("class=\"cand ", name, "\" stroke=\"", color,
                      "\" stroke-width=\"", Num(width), "\" stroke-opacity=\"",
                      Num(opacity * fade), "\"", dash);
}

std::string Polyline(const Frame& f, const std::vector<Eigen::Vector3d>& path,
                     absl::string_view attrs) {
  std::string points;
  for (size_t k = 0; k < path.size(); ++k) {
    absl::StrAppend(&points, k == 0 ? "" : " ", f.XY(path[k]));
  }
  return absl::StrCat("<polyline fill=\"none\" points=\"", points, "\" ", attrs,
                      "/>\n");
}

// Unit direction (pixels) in which the fan opens from p_e, for placing the
// label behind it; +x when the fan is degenerate.
Eigen::Vector2d FanDirectionPx(const FanSnapshot& fan) {
  Eigen::Vector2d d = Eigen::Vector2d::Zero();
  for (const auto& path : fan.paths) {
    if (path.empty()) continue;
    d += Eigen::Vector2d(path.back().x() - fan.p_e.x(),
                         -(path.back().y() - fan.p_e.y()));
  }
  if (fan.v_exp && d.norm() < 1e-9) {
    d = Eigen::Vector2d(fan.v_exp->x(), -fan.v_exp->y());
  }
  return d.norm() < 1e-9 ? Eigen::Vector2d(1.0, 0.0) : d.normalized();
}

bool Drawable(const FanSnapshot& fan, int k) {
  return k >= 0 && k < static_cast<int>(fan.paths.size()) &&
         fan.paths[k].size() >= 2;
}

// One fan's paths, drawn under the flown path: every candidate (dropped
// first, primaries on top) and the chosen one as a wide translucent band,
// which the flown path then runs along.
void AppendFanPaths(const Frame& f, const FanSnapshot& fan, double fade,
                    std::string* out) {
  absl::StrAppend(
      out, "<g class=\"fan\" fill=\"none\" stroke-linejoin=\"round\">\n");
  if (Drawable(fan, fan.chosen)) {
    absl::StrAppend(
        out, Polyline(f, fan.paths[fan.chosen],
                      absl::StrCat("class=\"chosen\" stroke=\"", kChosenColor,
                                   "\" stroke-width=\"6\" "
                                   "stroke-linecap=\"round\" stroke-opacity=\"",
                                   Num(0.45 * fade), "\"")));
  }
  for (const CandidateState pass :
       {CandidateState::kDropped, CandidateState::kLive,
        CandidateState::kSecondary, CandidateState::kPrimary}) {
    for (size_t k = 0; k < fan.paths.size(); ++k) {
      if (StateOf(fan, k) != pass || fan.paths[k].size() < 2) continue;
      absl::StrAppend(out,
                      Polyline(f, fan.paths[k], CandidateStyle(pass, fade)));
    }
  }
  absl::StrAppend(out, "</g>\n");
}

// One fan's markers, drawn over the flown path: a diamond at the end of the
// best candidate, p_unk as a cross, v_exp as an arrow, and p_e (hollow:
// partial, filled: full) labelled "P"/"F" with the stamp.
void AppendFanMarkers(const Frame& f, const FanSnapshot& fan,
                      std::string* out) {
  absl::StrAppend(out, "<g class=\"fan-markers\">\n");
  if (Drawable(fan, fan.best)) {
    const Eigen::Vector3d& end = fan.paths[fan.best].back();
    AppendDiamond(f.X(end.x()), f.Y(end.y()), 5.5,
                  "class=\"best\" fill=\"none\" stroke=\"#000000\" "
                  "stroke-width=\"1.3\"",
                  out);
  }
  AppendCross(f.X(fan.p_unk.x()), f.Y(fan.p_unk.y()), 4.0,
              absl::StrCat("class=\"p-unk\" stroke=\"", kUnknownPointColor,
                           "\" stroke-width=\"1.6\""),
              out);
  const double px = f.X(fan.p_e.x());
  const double py = f.Y(fan.p_e.y());
  if (fan.v_exp) {
    const Eigen::Vector2d v(fan.v_exp->x(), fan.v_exp->y());
    if (v.norm() > 1e-9) {
      const Eigen::Vector2d u = v.normalized() * kArrowLengthM * f.scale;
      AppendArrow(px, py, px + u.x(), py - u.y(), 9.0, kExplorationColor, out);
    }
  }
  const bool full = fan.occlusion_class == OcclusionClass::kFull;
  AppendCircle(
      px, py, 4.5,
      absl::StrCat("class=\"p-e\" fill=\"", full ? "#000000" : "#ffffff",
                   "\" stroke=\"#000000\" stroke-width=\"1.5\""),
      out);
  absl::StrAppend(out, "</g>\n");
  // Label behind p_e, away from the fan.
  const Eigen::Vector2d d = -FanDirectionPx(fan);
  const char* anchor =
      d.x() > 0.35 ? "start" : (d.x() < -0.35 ? "end" : "middle");
  AppendHaloText(px + 10.0 * d.x(), py + 10.0 * d.y() + 4.0,
                 absl::StrCat(full ? "F " : "P ", Num(fan.stamp_s), " s"),
                 absl::StrCat("class=\"fan-label\" font-size=\"11\" "
                              "font-weight=\"bold\" text-anchor=\"",
                              anchor, "\""),
                 out);
}

// ---------------------------------------------------------------------------
// Flown paths, start and goal.

double ColorScaleMax(const v1::Scenario& scenario,
                     const std::vector<PathSample>& path) {
  double v =
      scenario.limits().has_max_speed() ? scenario.limits().max_speed() : 0.0;
  double observed = 0.0;
  for (const PathSample& s : path) {
    if (std::isfinite(s.speed_mps)) observed = std::max(observed, s.speed_mps);
  }
  // Speeds above the limit (it is per axis) widen the scale to the next
  // 0.5 m/s so the colour bar never lies.
  if (observed > v) v = std::ceil(observed * 2.0) / 2.0;
  return v > 0.0 ? v : 1.0;
}

// One <line> per segment, coloured by the mean speed of its two samples.
void AppendSpeedPath(const Frame& f, const std::vector<PathSample>& path,
                     double v_max, std::string* out) {
  absl::StrAppend(out,
                  "<g id=\"flown-path\" stroke-width=\"3\" "
                  "stroke-linecap=\"round\">\n");
  for (size_t k = 1; k < path.size(); ++k) {
    const PathSample& a = path[k - 1];
    const PathSample& b = path[k];
    const double v = 0.5 * (a.speed_mps + b.speed_mps);
    AppendLine(f.X(a.p.x()), f.Y(a.p.y()), f.X(b.p.x()), f.Y(b.p.y()),
               absl::StrCat("stroke=\"", SpeedColor(v / v_max), "\""), out);
  }
  absl::StrAppend(out, "</g>\n");
}

// A run's path in one colour (several-runs mode).
void AppendRunPath(const Frame& f, const std::vector<PathSample>& path,
                   absl::string_view color, std::string* out) {
  if (path.size() < 2) return;
  std::vector<Eigen::Vector3d> points;
  points.reserve(path.size());
  for (const PathSample& s : path) points.push_back(s.p);
  absl::StrAppend(out,
                  Polyline(f, points,
                           absl::StrCat("class=\"run-path\" stroke=\"", color,
                                        "\" stroke-width=\"2.6\" "
                                        "stroke-opacity=\"0.9\" "
                                        "stroke-linejoin=\"round\" "
                                        "stroke-linecap=\"round\"")));
}

// A cross where a run that did not succeed ended.
void AppendEndMarker(const Frame& f, const TrialResult& trial,
                     absl::string_view color, std::string* out) {
  if (trial.trace.path.empty() || trial.metrics.outcome == Outcome::kSuccess) {
    return;
  }
  const Eigen::Vector3d& p = trial.trace.path.back().p;
  AppendCross(f.X(p.x()), f.Y(p.y()), 6.0,
              absl::StrCat("class=\"end\" stroke=\"", color,
                           "\" stroke-width=\"3\" stroke-linecap=\"round\""),
              out);
}

void AppendStartGoal(const Frame& f, const v1::Scenario& s, std::string* out) {
  const double sx = f.X(s.start().x());
  const double sy = f.Y(s.start().y());
  const double gx = f.X(s.goal().x());
  const double gy = f.Y(s.goal().y());
  absl::StrAppend(out, "<g id=\"start-goal\">\n");
  if (s.start_jitter_m() > 0.0) {
    AppendCircle(sx, sy, s.start_jitter_m() * f.scale,
                 "fill=\"none\" stroke=\"#000000\" stroke-width=\"0.8\" "
                 "stroke-dasharray=\"2,2\"",
                 out);
  }
  AppendCircle(sx, sy, 6.0,
               "class=\"start\" fill=\"#ffffff\" stroke=\"#000000\" "
               "stroke-width=\"2\"",
               out);
  if (s.goal_tolerance_m() > 0.0) {
    AppendCircle(
        gx, gy, s.goal_tolerance_m() * f.scale,
        "class=\"goal-tolerance\" fill=\"#ffd21f\" fill-opacity=\"0.15\" "
        "stroke=\"#000000\" stroke-width=\"1\" stroke-dasharray=\"4,3\"",
        out);
  }
  AppendStar(gx, gy, 10.0,
             "class=\"goal\" fill=\"#ffd21f\" stroke=\"#000000\" "
             "stroke-width=\"1.3\"",
             out);
  absl::StrAppend(out, "</g>\n");
  AppendHaloText(sx, sy + 20.0, "start",
                 "font-size=\"11\" text-anchor=\"middle\"", out);
  AppendHaloText(gx, gy + 23.0, "goal",
                 "font-size=\"11\" text-anchor=\"middle\"", out);
}

// ---------------------------------------------------------------------------
// The right-hand panel: colour bar, legend, figures.

enum class Swatch {
  kUnknown,
  kOccupied,
  kObstacle,
  kObstacleOffSlice,
  kPrimary,
  kSecondary,
  kDropped,
  kChosen,
  kBest,
  kPartial,
  kFull,
  kUnknownPoint,
  kExploration,
  kStart,
  kGoal,
  kFailedEnd
};

void AppendSwatch(Swatch s, double x, double y, std::string* out) {
  const double cx = x + kSwatchWidth / 2.0;
  const auto line = [&](absl::string_view style) {
    AppendLine(x, y, x + kSwatchWidth, y, style, out);
  };
  switch (s) {
    case Swatch::kUnknown:
      AppendRect(x, y - 6.0, kSwatchWidth, 12.0,
                 absl::StrCat("fill=\"", kUnknownFill,
                              "\" stroke=\"#bbbbbb\" stroke-width=\"0.5\""),
                 out);
      break;
    case Swatch::kOccupied:
      AppendRect(x, y - 6.0, kSwatchWidth, 12.0,
                 absl::StrCat("fill=\"", kOccupiedFill, "\""), out);
      break;
    case Swatch::kObstacle:
      AppendRect(x, y - 6.0, kSwatchWidth, 12.0,
                 absl::StrCat("fill=\"", kObstacleFill,
                              "\" fill-opacity=\"0.35\" stroke=\"",
                              kObstacleStroke, "\" stroke-width=\"1.5\""),
                 out);
      break;
    case Swatch::kObstacleOffSlice:
      AppendRect(x, y - 6.0, kSwatchWidth, 12.0,
                 absl::StrCat("fill=\"none\" stroke=\"", kObstacleStroke,
                              "\" stroke-width=\"1\" stroke-dasharray=\"3,3\""),
                 out);
      break;
    case Swatch::kPrimary:
      line(absl::StrCat("stroke=\"", kPrimaryColor, "\" stroke-width=\"1.5\""));
      break;
    case Swatch::kSecondary:
      line(absl::StrCat("stroke=\"", kSecondaryColor,
                        "\" stroke-width=\"1.5\""));
      break;
    case Swatch::kDropped:
      line(absl::StrCat("stroke=\"", kDroppedColor,
                        "\" stroke-width=\"1\" stroke-dasharray=\"4,3\""));
      break;
    case Swatch::kChosen:
      line(absl::StrCat("stroke=\"", kChosenColor,
                        "\" stroke-width=\"6\" stroke-opacity=\"0.45\" "
                        "stroke-linecap=\"round\""));
      break;
    case Swatch::kBest:
      AppendDiamond(cx, y, 5.5,
                    "fill=\"none\" stroke=\"#000000\" stroke-width=\"1.3\"",
                    out);
      break;
    case Swatch::kPartial:
    case Swatch::kFull:
      AppendCircle(
          cx, y, 4.5,
          absl::StrCat("fill=\"", s == Swatch::kFull ? "#000000" : "#ffffff",
                       "\" stroke=\"#000000\" stroke-width=\"1.5\""),
          out);
      break;
    case Swatch::kUnknownPoint:
      AppendCross(cx, y, 4.0,
                  absl::StrCat("stroke=\"", kUnknownPointColor,
                               "\" stroke-width=\"2\""),
                  out);
      break;
    case Swatch::kExploration:
      AppendArrow(x, y, x + kSwatchWidth, y, 9.0, kExplorationColor, out);
      break;
    case Swatch::kStart:
      AppendCircle(cx, y, 6.0,
                   "fill=\"#ffffff\" stroke=\"#000000\" stroke-width=\"2\"",
                   out);
      break;
    case Swatch::kGoal:
      AppendStar(cx, y, 9.0,
                 "fill=\"#ffd21f\" stroke=\"#000000\" stroke-width=\"1.3\"",
                 out);
      break;
    case Swatch::kFailedEnd:
      AppendCross(
          cx, y, 6.0,
          absl::StrCat("stroke=\"", kFailureColor,
                       "\" stroke-width=\"3\" stroke-linecap=\"round\""),
          out);
      break;
  }
}

// Vertical speed colour bar with five labelled ticks; returns its height.
double AppendColorBar(double x, double y, double v_max, std::string* out) {
  AppendText(x, y, "Speed [m/s]", "font-size=\"13\" font-weight=\"bold\"", out);
  const double top = y + 10.0;
  absl::StrAppend(out, "<g id=\"color-bar\">\n");
  // Drawn as thin bands (no gradient) so every renderer shows the same map.
  constexpr int kBands = 40;
  const double band = kColorBarHeight / kBands;
  for (int k = 0; k < kBands; ++k) {
    const double t = (k + 0.5) / kBands;
    AppendRect(x, top + kColorBarHeight - (k + 1) * band, kColorBarWidth,
               band + 0.3, absl::StrCat("fill=\"", SpeedColor(t), "\""), out);
  }
  AppendRect(x, top, kColorBarWidth, kColorBarHeight,
             "fill=\"none\" stroke=\"#000000\" stroke-width=\"0.8\"", out);
  // Ticks at a round step giving at most six intervals.
  double step = 0.1;
  for (const double s : {0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0}) {
    step = s;
    if (v_max / s <= 6.0 + 1e-9) break;
  }
  for (int k = 0; k * step <= v_max + 1e-9; ++k) {
    const double ty = top + kColorBarHeight * (1.0 - k * step / v_max);
    AppendLine(x + kColorBarWidth, ty, x + kColorBarWidth + 4.0, ty,
               "stroke=\"#000000\"", out);
    AppendText(x + kColorBarWidth + 7.0, ty + 4.0,
               absl::StrFormat("%.1f", k * step), "font-size=\"11\"", out);
  }
  absl::StrAppend(out, "</g>\n");
  return kColorBarHeight + 36.0;
}

struct LegendEntry {
  Swatch swatch;
  std::string text;
};

// Legend entries for the layers actually drawn.
std::vector<LegendEntry> LegendEntries(const World& world, double slice_z,
                                       const TrialTrace& trace, bool single,
                                       bool any_failed) {
  std::vector<LegendEntry> e;
  if (trace.known_map.nx > 0 && trace.known_map.ny > 0) {
    e.push_back({Swatch::kUnknown, "unknown (known map at the end)"});
    e.push_back({Swatch::kOccupied, "occupied (known map at the end)"});
  }
  bool off_slice = false;
  for (const auto& b : world.boxes()) {
    off_slice |= !(b.min().z() <= slice_z && slice_z <= b.max().z());
  }
  if (!world.boxes().empty() || world.has_voxels()) {
    e.push_back({Swatch::kObstacle, "obstacle (ground truth)"});
  }
  if (off_slice) {
    e.push_back({Swatch::kObstacleOffSlice, "obstacle above/below flight"});
  }
  if (!trace.fans.empty()) {
    e.push_back({Swatch::kPrimary, "candidate: primary"});
    e.push_back({Swatch::kSecondary, "candidate: secondary"});
    e.push_back({Swatch::kDropped, "candidate: dropped"});
    e.push_back({Swatch::kChosen, "candidate switched to"});
    e.push_back({Swatch::kBest, "best candidate at generation (end)"});
    e.push_back({Swatch::kPartial, "p_e, PARTIAL occlusion (P stamp)"});
    e.push_back({Swatch::kFull, "p_e, FULL occlusion (F stamp)"});
    e.push_back({Swatch::kUnknownPoint, "p_unk, first unknown point"});
    bool any_v_exp = false;
    for (const auto& fan : trace.fans) any_v_exp |= fan.v_exp.has_value();
    if (any_v_exp) e.push_back({Swatch::kExploration, "v_exp, exploration"});
  }
  e.push_back({Swatch::kStart, "start (dashed: jitter disc)"});
  e.push_back({Swatch::kGoal, "goal (dashed: tolerance)"});
  if (any_failed) {
    e.push_back({Swatch::kFailedEnd, single ? "where the failed run ended"
                                            : "where a failed run ended "
                                              "(in its colour)"});
  }
  return e;
}

double AppendLegend(double x, double y, const std::vector<LegendEntry>& entries,
                    std::string* out) {
  AppendText(x, y, "Legend", "font-size=\"13\" font-weight=\"bold\"", out);
  double row = y + 18.0;
  absl::StrAppend(out, "<g id=\"legend\" font-size=\"11\">\n");
  for (const LegendEntry& entry : entries) {
    AppendSwatch(entry.swatch, x, row - 4.0, out);
    AppendText(x + kSwatchWidth + 10.0, row, entry.text, "", out);
    row += kLegendRow;
  }
  absl::StrAppend(out, "</g>\n");
  return row - y + 8.0;
}

// The figures of one trial, one per line.
double AppendFigures(double x, double y, const TrialMetrics& m,
                     std::string* out) {
  AppendText(x, y, "Trial", "font-size=\"13\" font-weight=\"bold\"", out);
  std::vector<std::string> lines = {
      absl::StrCat("seed ", m.seed, ", outcome ", OutcomeName(m.outcome)),
      absl::StrCat("flight time ", Num(m.flight_time_s), " s, length ",
                   Num(m.trajectory_length_m), " m"),
      absl::StrCat("min clearance ", Num(m.min_clearance_m), " m"),
      absl::StrCat("replans ", m.replans, ", switches ", m.switches),
      absl::StrCat("occlusions: partial ", m.partial_occlusions, ", full ",
                   m.full_occlusions),
      absl::StrCat("emergency stops ", m.emergency_stops,
                   ", cannot stop before unknown ",
                   m.cannot_stop_before_unknown),
      absl::StrCat("replan time ", Num(m.replan_time_ms_mean), " +- ",
                   Num(m.replan_time_ms_std), " ms"),
  };
  for (const std::string& l : Wrap(m.detail, 52, 3)) lines.push_back(l);
  double row = y + 18.0;
  absl::StrAppend(out, "<g id=\"figures\" font-size=\"11\">\n");
  for (const std::string& l : lines) {
    AppendText(x, row, l, "", out);
    row += 15.0;
  }
  absl::StrAppend(out, "</g>\n");
  return row - y;
}

// One entry per run: colour swatch and "label: OUTCOME, t s, L m".
double AppendRunLegend(double x, double y, const std::vector<PlotRun>& runs,
                       const std::vector<const TrialResult*>& trials,
                       std::string* out) {
  AppendText(x, y, "Runs", "font-size=\"13\" font-weight=\"bold\"", out);
  double row = y + 18.0;
  for (size_t k = 0; k < runs.size(); ++k) {
    const char* color = kRunColors[k % kRunColors.size()];
    absl::StrAppend(out, "<g class=\"run-entry\" font-size=\"11\">\n");
    AppendLine(x, row - 4.0, x + kSwatchWidth, row - 4.0,
               absl::StrCat("stroke=\"", color, "\" stroke-width=\"3\""), out);
    AppendText(x + kSwatchWidth + 10.0, row,
               RunSummary(runs[k].label, trials[k]->metrics), "", out);
    absl::StrAppend(out, "</g>\n");
    row += kLegendRow;
  }
  if (!runs.empty()) {
    AppendText(x, row + 2.0,
               absl::StrCat("known map and fans: ", runs[0].label),
               "font-size=\"11\" fill=\"#555555\"", out);
    row += kLegendRow;
  }
  return row - y + 8.0;
}

// ---------------------------------------------------------------------------
// Header.

// Title and wrapped description; returns the y where the map may start.
double AppendHeader(const v1::Scenario& scenario,
                    const std::vector<PlotRun>& runs,
                    const std::vector<const TrialResult*>& trials,
                    std::string* out) {
  std::string title = scenario.name().empty() ? "scenario" : scenario.name();
  if (runs.size() == 1) {
    absl::StrAppend(&title, "  |  ",
                    RunSummary(runs[0].label, trials[0]->metrics));
  } else {
    absl::StrAppend(&title, "  |  ", runs.size(), " runs overlaid");
  }
  AppendText(kMarginLeft, kTitleTop, title,
             "id=\"title\" font-size=\"17\" font-weight=\"bold\"", out);
  double y = kTitleTop;
  for (const std::string& line :
       Wrap(scenario.description(), kSubtitleChars, kMaxSubtitleLines)) {
    y += kLineHeight;
    AppendText(kMarginLeft, y, line,
               "class=\"subtitle\" font-size=\"13\" fill=\"#444444\"", out);
  }
  return y + 24.0;
}

}  // namespace

std::string RenderSvg(const World& world, const v1::Scenario& scenario,
                      const std::vector<PlotRun>& runs) {
  // A run without a trial draws as an empty one (the precondition is a
  // non-empty list of runs with trials; misuse still yields a document).
  static const TrialResult kEmpty;
  std::vector<const TrialResult*> trials;
  for (const PlotRun& r : runs) trials.push_back(r.trial ? r.trial : &kEmpty);
  const TrialResult& first = trials.empty() ? kEmpty : *trials[0];
  const bool single = runs.size() <= 1;

  // Header first, into its own buffer: its height places the map.
  std::string header;
  const std::vector<PlotRun> header_runs =
      runs.empty() ? std::vector<PlotRun>{PlotRun{"", &kEmpty}} : runs;
  const double map_top = AppendHeader(
      scenario, header_runs,
      trials.empty() ? std::vector<const TrialResult*>{&kEmpty} : trials,
      &header);
  const Frame f = MakeFrame(world.bounds(), map_top);

  const MapSlice& slice = first.trace.known_map;
  const double slice_z =
      (slice.nx > 0 && slice.ny > 0) ? slice.z_m : scenario.start().z();

  // Map area, clipped to the bounds.
  std::string map;
  AppendRect(f.left, f.top, f.width(), f.height(),
             "fill=\"#ffffff\" stroke=\"none\"", &map);
  absl::StrAppend(&map, "<g clip-path=\"url(#map-clip)\">\n");
  AppendKnownMap(f, slice, &map);
  AppendGrid(f, &map);
  AppendObstacles(f, world, slice_z, &map);
  for (const FanSnapshot& fan : first.trace.fans) {
    AppendFanPaths(f, fan, single ? 1.0 : 0.5, &map);
  }
  double v_max = 1.0;
  if (single) {
    v_max = ColorScaleMax(scenario, first.trace.path);
    AppendSpeedPath(f, first.trace.path, v_max, &map);
    AppendEndMarker(f, first, kFailureColor, &map);
  } else {
    for (size_t k = 0; k < trials.size(); ++k) {
      const char* color = kRunColors[k % kRunColors.size()];
      AppendRunPath(f, trials[k]->trace.path, color, &map);
      AppendEndMarker(f, *trials[k], color, &map);
    }
  }
  for (const FanSnapshot& fan : first.trace.fans) {
    AppendFanMarkers(f, fan, &map);
  }
  AppendStartGoal(f, scenario, &map);
  absl::StrAppend(&map, "</g>\n");
  AppendRect(f.left, f.top, f.width(), f.height(),
             "fill=\"none\" stroke=\"#000000\" stroke-width=\"1\"", &map);
  AppendTicksAndScale(f, &map);

  // Right-hand panel.
  std::string panel;
  const double px = f.left + f.width() + kPanelGap;
  double py = f.top + 4.0;
  if (single) {
    py += AppendColorBar(px, py, v_max, &panel);
  } else {
    py += AppendRunLegend(px, py, runs, trials, &panel);
  }
  bool any_failed = false;
  for (const TrialResult* t : trials) {
    any_failed |=
        !t->trace.path.empty() && t->metrics.outcome != Outcome::kSuccess;
  }
  py += AppendLegend(
      px, py, LegendEntries(world, slice_z, first.trace, single, any_failed),
      &panel);
  if (single && !runs.empty())
    py += AppendFigures(px, py, first.metrics, &panel);

  const double width = px + kPanelWidth + kMarginRight;
  const double height = std::max(f.top + f.height() + kMarginBottom, py + 16.0);

  std::string svg;
  absl::StrAppend(
      &svg, "<?xml version=\"1.0\" encoding=\"UTF-8\" standalone=\"no\"?>\n",
      "<svg xmlns=\"http://www.w3.org/2000/svg\" version=\"1.1\" width=\"",
      Num(width), "\" height=\"", Num(height), "\" viewBox=\"0 0 ", Num(width),
      " ", Num(height), "\" font-family=\"", kFont, "\">\n");
  absl::StrAppend(&svg, "<title>", Escape(scenario.name()), "</title>\n");
  absl::StrAppend(&svg, "<defs><clipPath id=\"map-clip\">");
  AppendRect(f.left, f.top, f.width(), f.height(), "", &svg);
  absl::StrAppend(&svg, "</clipPath></defs>\n");
  AppendRect(0, 0, width, height, "fill=\"#fafafa\"", &svg);
  absl::StrAppend(&svg, header, map, panel, "</svg>\n");
  return svg;
}

}  // namespace blindspot::sim
