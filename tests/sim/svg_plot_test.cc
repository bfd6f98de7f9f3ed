#include "core/sim/svg_plot.h"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cctype>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <set>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace blindspot::sim {
namespace {

using occlusion::CandidateState;
using occlusion::OcclusionClass;

// ---------------------------------------------------------------------------
// A minimal XML well-formedness checker: balanced and matching tags, one
// root element, quoted attributes without duplicates or '<', and every '&'
// starting a known entity. Returns "" when well-formed, else the problem.

bool IsNameChar(char c) {
  return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' ||
         c == ':' || c == '.';
}

// Checks the entities in `s`; "" when all are known.
std::string CheckEntities(const std::string& s) {
  for (size_t i = s.find('&'); i != std::string::npos; i = s.find('&', i + 1)) {
    const size_t semi = s.find(';', i);
    if (semi == std::string::npos) return "unterminated entity";
    const std::string name = s.substr(i + 1, semi - i - 1);
    static const std::set<std::string> kKnown = {"amp", "lt", "gt", "quot",
                                                 "apos"};
    if (!kKnown.count(name) && !(name.size() > 1 && name[0] == '#')) {
      return "unknown entity &" + name + ";";
    }
  }
  return "";
}

std::string CheckXml(const std::string& doc) {
  size_t i = 0;
  if (doc.compare(0, 5, "<?xml") == 0) {
    i = doc.find("?>");
    if (i == std::string::npos) return "unterminated prolog";
    i += 2;
  }
  std::vector<std::string> stack;
  int roots = 0;
  while (i < doc.size()) {
    const size_t lt = doc.find('<', i);
    const std::string text = doc.substr(i, lt - i);
    if (std::string e = CheckEntities(text); !e.empty()) return e;
    if (stack.empty() &&
        text.find_first_not_of(" \n\t\r") != std::string::npos) {
      return "text outside the root";
    }
    if (lt == std::string::npos) break;
    if (doc.compare(lt, 4, "<!--") == 0) {
      const size_t end = doc.find("-->", lt);
      if (end == std::string::npos) return "unterminated comment";
      i = end + 3;
      continue;
    }
    size_t p = lt + 1;
    const bool closing = p < doc.size() && doc[p] == '/';
    if (closing) ++p;
    const size_t name_start = p;
    while (p < doc.size() && IsNameChar(doc[p])) ++p;
    const std::string name = doc.substr(name_start, p - name_start);
    if (name.empty()) return "empty tag name at " + std::to_string(lt);
    if (closing) {
      if (stack.empty() || stack.back() != name) {
        return "unmatched </" + name + ">";
      }
      stack.pop_back();
      if (p >= doc.size() || doc[p] != '>') return "bad end tag " + name;
      i = p + 1;
      continue;
    }
    // Attributes.
    std::set<std::string> attrs;
    bool self_closing = false;
    while (true) {
      while (p < doc.size() &&
             std::isspace(static_cast<unsigned char>(doc[p]))) {
        ++p;
      }
      if (p >= doc.size()) return "unterminated tag " + name;
      if (doc[p] == '>') break;
      if (doc.compare(p, 2, "/>") == 0) {
        self_closing = true;
        ++p;
        break;
      }
      const size_t a = p;
      while (p < doc.size() && IsNameChar(doc[p])) ++p;
      const std::string attr = doc.substr(a, p - a);
      if (attr.empty() || p + 1 >= doc.size() || doc[p] != '=' ||
          doc[p + 1] != '"') {
        return "bad attribute in <" + name + "> at " + std::to_string(a);
      }
      if (!attrs.insert(attr).second) {
        return "duplicate attribute " + attr + " in <" + name + ">";
      }
      const size_t end = doc.find('"', p + 2);
      if (end == std::string::npos) return "unterminated attribute " + attr;
      const std::string value = doc.substr(p + 2, end - p - 2);
      if (value.find('<') != std::string::npos) return "'<' in " + attr;
      if (std::string e = CheckEntities(value); !e.empty()) return e;
      p = end + 1;
    }
    if (stack.empty()) ++roots;
    if (!self_closing) stack.push_back(name);
    i = p + 1;
  }
  if (!stack.empty()) return "unclosed <" + stack.back() + ">";
  if (roots != 1) return "expected one root, got " + std::to_string(roots);
  return "";
}

// ---------------------------------------------------------------------------
// Counting helpers.

int Count(const std::string& haystack, const std::string& needle) {
  int n = 0;
  for (size_t p = haystack.find(needle); p != std::string::npos;
       p = haystack.find(needle, p + needle.size())) {
    ++n;
  }
  return n;
}

// The body of the first <g id="ID" ...> ... </g> (groups of the plot with an
// id hold no nested groups).
std::string Group(const std::string& svg, const std::string& id) {
  const size_t start = svg.find("<g id=\"" + id + "\"");
  if (start == std::string::npos) return "";
  const size_t end = svg.find("</g>", start);
  return svg.substr(start, end - start);
}

// ---------------------------------------------------------------------------
// Fixtures: a corridor with a wall, a floor slab below the flight, a
// curved flown path, a PARTIAL and a FULL fan and a known map.

World MakeWorld() {
  return World::FromBoxes(
      Eigen::AlignedBox3d(Eigen::Vector3d(-1, -4, 0),
                          Eigen::Vector3d(15, 5, 3)),
      {Eigen::AlignedBox3d(Eigen::Vector3d(5, -1, 0),
                           Eigen::Vector3d(5.3, 5, 3)),
       Eigen::AlignedBox3d(Eigen::Vector3d(9, -4, 0),
                           Eigen::Vector3d(9.3, -3.0, 3)),
       Eigen::AlignedBox3d(Eigen::Vector3d(11, 3, 0),
                           Eigen::Vector3d(13, 4, 0.2))});  // low, off-slice
}

v1::Scenario MakeScenario() {
  v1::Scenario s;
  s.set_name("walls & <doors>");
  s.set_description(
      "two walls, the second hides the way to the goal: the framework must "
      "see a PARTIAL then a FULL occlusion \"and\" survive");
  s.mutable_start()->set_x(0);
  s.mutable_start()->set_y(0);
  s.mutable_start()->set_z(1);
  s.mutable_goal()->set_x(13);
  s.mutable_goal()->set_y(-2);
  s.mutable_goal()->set_z(1);
  s.mutable_limits()->set_max_speed(5.0);
  s.set_goal_tolerance_m(0.5);
  s.set_start_jitter_m(0.2);
  return s;
}

// A fan of `n` straight candidates of 2 m from p_e around `heading`.
FanSnapshot MakeFan(const Eigen::Vector3d& p_e, double heading, int n,
                    OcclusionClass cls, double stamp) {
  FanSnapshot fan;
  fan.stamp_s = stamp;
  fan.occlusion_class = cls;
  fan.p_e = p_e;
  for (int k = 0; k < n; ++k) {
    const double a = heading - 0.8 + 1.6 * k / (n - 1);
    std::vector<Eigen::Vector3d> path;
    for (int s = 0; s <= 20; ++s) {
      const double r = 2.0 * s / 20.0;
      // A slight bend so the candidates look like polynomials.
      path.push_back(p_e + Eigen::Vector3d(r * std::cos(a + 0.1 * r * r / 4),
                                           r * std::sin(a + 0.1 * r * r / 4),
                                           0.0));
    }
    fan.paths.push_back(path);
    fan.states.push_back(k % 3 == 0   ? CandidateState::kDropped
                         : k % 3 == 1 ? CandidateState::kPrimary
                                      : CandidateState::kSecondary);
  }
  fan.p_unk = p_e + Eigen::Vector3d(1.2 * std::cos(heading),
                                    1.2 * std::sin(heading), 0);
  return fan;
}

TrialResult MakeTrial() {
  TrialResult t;
  t.metrics.seed = 3;
  t.metrics.outcome = Outcome::kSuccess;
  t.metrics.detail = "reached the goal";
  t.metrics.flight_time_s = 7.5;
  t.metrics.trajectory_length_m = 18.25;
  t.metrics.min_clearance_m = 0.42;
  t.metrics.replans = 4;
  t.metrics.switches = 2;
  t.metrics.partial_occlusions = 1;
  t.metrics.full_occlusions = 1;
  // A path over the first wall's gap and around the second wall.
  const int n = 150;
  for (int k = 0; k < n; ++k) {
    const double u = static_cast<double>(k) / (n - 1);
    PathSample s;
    s.t_s = 7.5 * u;
    s.p =
        Eigen::Vector3d(13.0 * u, -1.8 * std::sin(M_PI * u) - 2.0 * u * u, 1.0);
    s.speed_mps = 4.8 * std::sin(M_PI * u) + 0.2;
    t.trace.path.push_back(s);
  }
  FanSnapshot partial = MakeFan(Eigen::Vector3d(4.0, -1.67, 1), -0.3, 7,
                                OcclusionClass::kPartial, 1.85);
  partial.best = 1;
  partial.chosen = 4;
  FanSnapshot full = MakeFan(Eigen::Vector3d(7.5, -2.42, 1), 0.1, 5,
                             OcclusionClass::kFull, 4.2);
  full.v_exp = Eigen::Vector3d(0.6, -0.8, 0.0);
  full.best = 2;
  full.chosen = -1;
  t.trace.fans = {partial, full};

  // Known map, 0.1 m: free along the flown corridor, occupied on the walls
  // as far as they were seen, unknown elsewhere.
  MapSlice& m = t.trace.known_map;
  m.z_m = 1.0;
  m.resolution_m = 0.1;
  m.origin_m = Eigen::Vector2d(-1, -4);
  m.nx = 160;
  m.ny = 90;
  m.states.assign(m.nx * m.ny, 0);
  for (int j = 0; j < m.ny; ++j) {
    for (int i = 0; i < m.nx; ++i) {
      const double x = m.origin_m.x() + (i + 0.5) * m.resolution_m;
      const double y = m.origin_m.y() + (j + 0.5) * m.resolution_m;
      uint8_t& c = m.states[j * m.nx + i];
      for (const PathSample& s : t.trace.path) {
        if ((Eigen::Vector2d(x, y) - s.p.head<2>()).norm() < 2.5) c = 1;
      }
      const bool wall1 = x > 5.0 && x < 5.3 && y > -1.0 && y < 1.5;
      const bool wall2 = x > 9.0 && x < 9.3 && y > -4.0 && y < -3.0;
      if (c == 1 && (wall1 || wall2)) c = 2;
    }
  }
  return t;
}

// ---------------------------------------------------------------------------

TEST(SvgPlotTest, SingleRunIsWellFormedStandaloneSvg) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  EXPECT_EQ(CheckXml(svg), "");
  EXPECT_EQ(svg.rfind("<?xml", 0), 0u);
  EXPECT_NE(svg.find("xmlns=\"http://www.w3.org/2000/svg\""),
            std::string::npos);
  EXPECT_NE(svg.find("version=\"1.1\""), std::string::npos);
  // No external resources.
  EXPECT_EQ(svg.find("href"), std::string::npos);
  EXPECT_EQ(svg.find("http://", svg.find("xmlns=") + 40), std::string::npos);
}

TEST(SvgPlotTest, XmlCheckerRejectsBrokenDocuments) {
  // The checker must be able to fail for the test above to mean anything.
  EXPECT_EQ(CheckXml("<svg><g></g></svg>"), "");
  EXPECT_NE(CheckXml("<svg><g></svg>"), "");
  EXPECT_NE(CheckXml("<svg><text>a & b</text></svg>"), "");
  EXPECT_NE(CheckXml("<svg><rect x=\"1\" x=\"2\"/></svg>"), "");
  EXPECT_NE(CheckXml("<svg/><svg/>"), "");
}

TEST(SvgPlotTest, OnePolylinePerCandidateAndTheChosenHighlighted) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  EXPECT_EQ(Count(svg, "<polyline"), 7 + 5 + 1);
  EXPECT_EQ(Count(svg, "class=\"cand "), 7 + 5);
  EXPECT_EQ(Count(svg, "class=\"cand dropped\""), 3 + 2);
  EXPECT_EQ(Count(svg, "class=\"chosen\""), 1);  // the FULL fan chose none
  EXPECT_EQ(Count(svg, "class=\"best\""), 2);
  EXPECT_EQ(Count(svg, "class=\"p-e\""), 2);
  EXPECT_EQ(Count(svg, "class=\"p-unk\""), 2 * 2);  // two lines per cross
  // Class labels with stamps, and one arrow for the one v_exp.
  EXPECT_NE(svg.find(">P 1.85 s</text>"), std::string::npos);
  EXPECT_NE(svg.find(">F 4.20 s</text>"), std::string::npos);
}

TEST(SvgPlotTest, FlownPathHasOneSegmentPerSampleInterval) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  const std::string path = Group(svg, "flown-path");
  ASSERT_FALSE(path.empty());
  EXPECT_EQ(Count(path, "<line"),
            static_cast<int>(trial.trace.path.size()) - 1);
  // Slow ends and a fast middle get different colours: many distinct ones.
  std::set<std::string> colors;
  for (size_t p = path.find("stroke=\"#"); p != std::string::npos;
       p = path.find("stroke=\"#", p + 1)) {
    colors.insert(path.substr(p + 8, 7));
  }
  EXPECT_GE(colors.size(), 10u);
  // The colour bar is labelled up to the scenario's max speed.
  EXPECT_NE(Group(svg, "color-bar").find(">5.0</text>"), std::string::npos);
}

TEST(SvgPlotTest, SpecialCharactersAreEscaped) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"a<b>&c", &trial}});
  EXPECT_EQ(svg.find("walls & <doors>"), std::string::npos);
  EXPECT_NE(svg.find("walls &amp; &lt;doors&gt;"), std::string::npos);
  EXPECT_NE(svg.find("a&lt;b&gt;&amp;c: SUCCESS, 7.50 s, 18.25 m"),
            std::string::npos);
  EXPECT_NE(svg.find("&quot;and&quot;"), std::string::npos);
  EXPECT_EQ(CheckXml(svg), "");
}

TEST(SvgPlotTest, KnownMapMergesRunsAlongX) {
  const World world = MakeWorld();
  TrialResult trial;
  MapSlice& m = trial.trace.known_map;
  m.z_m = 1.0;
  m.resolution_m = 0.5;
  m.origin_m = Eigen::Vector2d(0, 0);
  m.nx = 10;
  m.ny = 3;
  m.states.assign(m.nx * m.ny, 1);  // free
  // Row 0: occupied at 1-2 and at 5; row 2: occupied at 7-9. Row 1:
  // unknown at 0-3 and at 9.
  for (int i : {1, 2, 5}) m.states[0 * m.nx + i] = 2;
  for (int i : {7, 8, 9}) m.states[2 * m.nx + i] = 2;
  for (int i : {0, 1, 2, 3, 9}) m.states[1 * m.nx + i] = 0;
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  EXPECT_EQ(Count(Group(svg, "occupied-cells"), "<rect"), 3);
  EXPECT_EQ(Count(Group(svg, "unknown-cells"), "<rect"), 2);
  // The run 1-2 of row 0 is 1 m wide and 0.5 m high: 50 x 25 px at 50 px/m.
  EXPECT_NE(
      Group(svg, "occupied-cells").find("width=\"50.00\" height=\"25.00\""),
      std::string::npos);
  EXPECT_EQ(CheckXml(svg), "");
}

TEST(SvgPlotTest, MalformedMapSliceIsSkipped) {
  const World world = MakeWorld();
  TrialResult trial;
  trial.trace.known_map.nx = 10;
  trial.trace.known_map.ny = 10;
  trial.trace.known_map.states.assign(7, 2);  // wrong size
  const std::string svg =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  EXPECT_EQ(Group(svg, "occupied-cells"), "");
  EXPECT_EQ(CheckXml(svg), "");
}

TEST(SvgPlotTest, OverlayHasOnePathAndLegendEntryPerRun) {
  const World world = MakeWorld();
  TrialResult a = MakeTrial();
  TrialResult b = MakeTrial();
  b.metrics.outcome = Outcome::kCollision;
  b.metrics.flight_time_s = 3.0;
  b.metrics.trajectory_length_m = 6.5;
  b.trace.path.resize(60);
  for (PathSample& s : b.trace.path) s.p.y() += 0.6;
  TrialResult c = MakeTrial();
  c.metrics.outcome = Outcome::kTimeout;
  for (PathSample& s : c.trace.path) s.p.y() -= 0.5;
  const std::string svg =
      RenderSvg(world, MakeScenario(),
                {PlotRun{"framework", &a}, PlotRun{"optimistic", &b},
                 PlotRun{"conservative", &c}});
  EXPECT_EQ(CheckXml(svg), "");
  EXPECT_EQ(Count(svg, "class=\"run-entry\""), 3);
  EXPECT_EQ(Count(svg, "class=\"run-path\""), 3);
  EXPECT_NE(svg.find(">framework: SUCCESS, 7.50 s, 18.25 m</text>"),
            std::string::npos);
  EXPECT_NE(svg.find(">optimistic: COLLISION, 3.00 s, 6.50 m</text>"),
            std::string::npos);
  // Fans of the first run only; no speed colouring.
  EXPECT_EQ(Count(svg, "class=\"cand "), 7 + 5);
  EXPECT_EQ(Group(svg, "flown-path"), "");
  // The failed runs' ends are marked.
  EXPECT_EQ(Count(svg, "class=\"end\""), 2 * 2);
}

TEST(SvgPlotTest, OutputIsDeterministic) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  const TrialResult copy = MakeTrial();
  const std::string first =
      RenderSvg(world, MakeScenario(), {PlotRun{"framework", &trial}});
  const std::string second =
      RenderSvg(MakeWorld(), MakeScenario(), {PlotRun{"framework", &copy}});
  EXPECT_EQ(first, second);
  const std::vector<PlotRun> overlay = {PlotRun{"a", &trial},
                                        PlotRun{"b", &copy}};
  EXPECT_EQ(RenderSvg(world, MakeScenario(), overlay),
            RenderSvg(world, MakeScenario(), overlay));
}

TEST(SvgPlotTest, DegenerateInputsStillGiveADocument) {
  const World world = MakeWorld();
  TrialResult trial;
  FanSnapshot fan;  // states shorter than paths, indices out of range
  fan.paths = {{Eigen::Vector3d(1, 1, 1), Eigen::Vector3d(2, 1, 1)},
               {Eigen::Vector3d(1, 1, 1)}};
  fan.best = 7;
  fan.chosen = 1;  // a one-point path cannot be drawn
  trial.trace.fans = {fan};
  trial.trace.path = {PathSample{}};
  const std::string svg = RenderSvg(
      world, v1::Scenario(), {PlotRun{"x", &trial}, PlotRun{"null", nullptr}});
  EXPECT_EQ(CheckXml(svg), "");
  EXPECT_EQ(Count(svg, "class=\"cand "), 1);
  EXPECT_EQ(Count(svg, "class=\"chosen\""), 0);
  EXPECT_EQ(Count(svg, "class=\"run-entry\""), 2);
}

// Writes example plots for people to look at (convert with rsvg-convert).
// The plots a run writes survive the trip through a file byte for byte and
// stay well-formed, for a single run and an overlay (in the test's own
// temporary directory, which the runner cleans).
TEST(SvgPlotTest, PlotsRoundTripThroughAFile) {
  const World world = MakeWorld();
  const TrialResult trial = MakeTrial();
  TrialResult other = MakeTrial();
  other.metrics.outcome = Outcome::kCollision;
  other.trace.path.resize(70);
  for (PathSample& s : other.trace.path) s.p.y() += 0.8;
  const v1::Scenario scenario = MakeScenario();
  const std::string single =
      RenderSvg(world, scenario, {PlotRun{"framework", &trial}});
  const std::string overlay =
      RenderSvg(world, scenario,
                {PlotRun{"framework", &trial}, PlotRun{"optimistic", &other}});
  ASSERT_NE(single, overlay);
  for (const std::string* svg : {&single, &overlay}) {
    const std::string path = ::testing::TempDir() + "/blindspot_plot.svg";
    {
      std::ofstream out(path, std::ios::binary);
      out << *svg;
      ASSERT_TRUE(out.good()) << path;
    }
    std::ifstream in(path, std::ios::binary);
    const std::string back((std::istreambuf_iterator<char>(in)),
                           std::istreambuf_iterator<char>());
    EXPECT_EQ(back, *svg);
    EXPECT_EQ(CheckXml(back), "");
    std::remove(path.c_str());
  }
}

}  // namespace
}  // namespace blindspot::sim
