#include "core/sim/depth_camera.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace blindspot::sim {
namespace {

using Box = Eigen::AlignedBox3d;
using V3 = Eigen::Vector3d;

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
// Depth is stored as float32: a few float ulps at metres.
constexpr double kDepthTol = 1e-6;

Box BigBounds() { return Box(V3(-50, -50, -50), V3(50, 50, 50)); }

DepthCamera::Config NoiselessConfig(double range_m) {
  DepthCamera::Config config;
  config.range_m = range_m;
  config.depth_noise_std_m = 0.0;
  return config;
}

// A wall facing -x whose near face is the plane x = x_m, large enough to
// fill the default field of view from anywhere near the origin.
Box WallAtX(double x_m) {
  return Box(V3(x_m, -40, -40), V3(x_m + 0.2, 40, 40));
}

int CountReturns(const DepthFrameData& frame) {
  int n = 0;
  for (float d : frame.depth_m) n += d > 0.0f ? 1 : 0;
  return n;
}

TEST(DepthCameraPose, YawZeroLooksAlongXWithXRightAndYDown) {
  const V3 p(1, 2, 3);
  const Eigen::Isometry3d T = CameraPose(p, 0.0);
  EXPECT_TRUE(T.translation().isApprox(p));
  EXPECT_TRUE((T.linear() * V3::UnitZ()).isApprox(V3(1, 0, 0)));   // forward
  EXPECT_TRUE((T.linear() * V3::UnitX()).isApprox(V3(0, -1, 0)));  // right
  EXPECT_TRUE((T.linear() * V3::UnitY()).isApprox(V3(0, 0, -1)));  // down
  EXPECT_NEAR(T.linear().determinant(), 1.0, 1e-12);
}

TEST(DepthCameraPose, YawNinetyLooksAlongY) {
  const Eigen::Isometry3d T = CameraPose(V3::Zero(), 90.0 * kDeg);
  EXPECT_TRUE((T.linear() * V3::UnitZ()).isApprox(V3(0, 1, 0), 1e-12));
  EXPECT_TRUE((T.linear() * V3::UnitX()).isApprox(V3(1, 0, 0), 1e-12));
  EXPECT_TRUE((T.linear() * V3::UnitY()).isApprox(V3(0, 0, -1), 1e-12));
  EXPECT_TRUE((T.linear().transpose() * T.linear())
                  .isApprox(Eigen::Matrix3d::Identity(), 1e-12));
}

TEST(DepthCamera, IntrinsicsFromFieldOfView) {
  const DepthCamera camera(DepthCamera::Config{});  // 160 x 120, 90 x 60 deg
  const map::PinholeIntrinsics& k = camera.intrinsics();
  EXPECT_EQ(k.width, 160);
  EXPECT_EQ(k.height, 120);
  EXPECT_NEAR(k.fx, 80.0, 1e-9);                   // 80 / tan(45 deg)
  EXPECT_NEAR(k.fy, 60.0 * std::sqrt(3.0), 1e-9);  // 60 / tan(30 deg)
  EXPECT_EQ(k.cx, 79.5);
  EXPECT_EQ(k.cy, 59.5);
}

TEST(DepthCamera, ConfigFromScenarioSensor) {
  v1::Sensor sensor;
  sensor.set_range(6.5);
  sensor.set_hfov_deg(70);
  sensor.set_vfov_deg(50);
  sensor.set_width(64);
  sensor.set_height(48);
  sensor.set_depth_noise_std(0.03);
  const DepthCamera::Config c = DepthCamera::Config::FromScenario(sensor);
  EXPECT_EQ(c.range_m, 6.5);
  EXPECT_EQ(c.hfov_deg, 70);
  EXPECT_EQ(c.vfov_deg, 50);
  EXPECT_EQ(c.width, 64);
  EXPECT_EQ(c.height, 48);
  EXPECT_EQ(c.depth_noise_std_m, 0.03);
}

TEST(DepthCamera, WallHidesTheBoxBehindIt) {
  const Box hidden(V3(5, -0.5, 0.5), V3(6, 0.5, 1.5));
  const Box wall(V3(3, -2, 0), V3(3.2, 2, 3));  // covers the box's view cone
  const DepthCamera camera(NoiselessConfig(8.0));
  const Eigen::Isometry3d T = CameraPose(V3(0, 0, 1), 0.0);
  auto on_hidden = [&](const Eigen::Vector3f& p) {
    Box near_hidden = hidden;
    near_hidden.extend(hidden.min() - V3::Constant(1e-3));
    near_hidden.extend(hidden.max() + V3::Constant(1e-3));
    return near_hidden.contains(p.cast<double>());
  };

  // Without the wall, the camera sees the box.
  const World open = World::FromBoxes(BigBounds(), {hidden});
  const std::vector<Eigen::Vector3f> seen =
      camera.Render(open, T, nullptr).ToPointCloud();
  int on_box = 0;
  for (const Eigen::Vector3f& p : seen) on_box += on_hidden(p) ? 1 : 0;
  EXPECT_GT(on_box, 50);

  // With the wall, no return comes from the box.
  const World walled = World::FromBoxes(BigBounds(), {wall, hidden});
  const DepthFrameData frame = camera.Render(walled, T, nullptr);
  const std::vector<Eigen::Vector3f> cloud = frame.ToPointCloud();
  EXPECT_EQ(static_cast<int>(cloud.size()), CountReturns(frame));
  EXPECT_GT(cloud.size(), 1000u);
  for (const Eigen::Vector3f& p : cloud) {
    ASSERT_FALSE(on_hidden(p)) << p.transpose();
    // Every return lies on the wall (its near face or its top/sides).
    Box near_wall = wall;
    near_wall.extend(wall.min() - V3::Constant(1e-4));
    near_wall.extend(wall.max() + V3::Constant(1e-4));
    ASSERT_TRUE(near_wall.contains(p.cast<double>())) << p.transpose();
  }
}

TEST(DepthCamera, DepthIsTheAnalyticZDistanceToAFacingWall) {
  const double d = 2.5;
  const V3 p(1.0, 0.3, 1.2);
  const World world = World::FromBoxes(BigBounds(), {WallAtX(p.x() + d)});
  const DepthCamera camera(NoiselessConfig(8.0));
  const DepthFrameData frame =
      camera.Render(world, CameraPose(p, 0.0), nullptr);
  ASSERT_EQ(frame.depth_m.size(), 160u * 120u);
  // Depth is the z coordinate: d at every pixel, the corners included
  // (whose rays are longer).
  for (float depth : frame.depth_m) ASSERT_NEAR(depth, d, kDepthTol);

  // Back-projected, every point lies on the wall plane x = 3.5; the top-left
  // pixel (u, v) = (0, 0) is left (+y) and up (+z) of the optical axis.
  const std::vector<Eigen::Vector3f> cloud = frame.ToPointCloud();
  ASSERT_EQ(cloud.size(), 160u * 120u);
  for (const Eigen::Vector3f& q : cloud) ASSERT_NEAR(q.x(), 3.5, 1e-5);
  const double fx = 80.0, fy = 60.0 * std::sqrt(3.0);
  EXPECT_NEAR(cloud[0].y(), 0.3 + 79.5 / fx * d, 1e-5);
  EXPECT_NEAR(cloud[0].z(), 1.2 + 59.5 / fy * d, 1e-5);
  // The bottom-right pixel: right (-y) and down (-z).
  EXPECT_NEAR(cloud.back().y(), 0.3 - 79.5 / fx * d, 1e-5);
  EXPECT_NEAR(cloud.back().z(), 1.2 - 59.5 / fy * d, 1e-5);
}

TEST(DepthCamera, DepthOfAnObliqueWall) {
  // Yaw 30 deg towards the wall x = 3: the pixel ray (xn, yn, 1) has world
  // x component sin(yaw) xn + cos(yaw), so depth = 3 / (cos + sin xn).
  const double yaw = 30.0 * kDeg;
  const World world = World::FromBoxes(BigBounds(), {WallAtX(3.0)});
  const DepthCamera camera(NoiselessConfig(30.0));  // all within range
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), yaw), nullptr);
  const map::PinholeIntrinsics& k = camera.intrinsics();
  for (int v : {0, 37, 119}) {
    for (int u : {0, 80, 159}) {
      const double xn = (u - k.cx) / k.fx;
      const double expected = 3.0 / (std::cos(yaw) + std::sin(yaw) * xn);
      EXPECT_NEAR(frame.depth_m[v * k.width + u], expected, 2e-6)
          << "u " << u << " v " << v;
    }
  }
}

TEST(DepthCamera, YawNinetySeesTheWallAlongY) {
  const World world =
      World::FromBoxes(BigBounds(), {Box(V3(-40, 2, -40), V3(40, 2.2, 40))});
  const DepthCamera camera(NoiselessConfig(4.0));
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), 90.0 * kDeg), nullptr);
  for (float depth : frame.depth_m) ASSERT_NEAR(depth, 2.0, kDepthTol);
  // Looking along -y sees nothing.
  const DepthFrameData away =
      camera.Render(world, CameraPose(V3::Zero(), -90.0 * kDeg), nullptr);
  EXPECT_EQ(CountReturns(away), 0);
}

TEST(DepthCamera, NothingBeyondRange) {
  DepthCamera::Config config;  // range 4 m, noise 0.01 m
  const DepthCamera camera(config);
  const World world = World::FromBoxes(BigBounds(), {WallAtX(4.5)});
  std::mt19937_64 rng(3);
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), 0.0), &rng);
  EXPECT_EQ(CountReturns(frame), 0);
  EXPECT_TRUE(frame.ToPointCloud().empty());
}

TEST(DepthCamera, RangeIsMeasuredAlongTheRay) {
  // A wall at depth 3.6 with range 4: the pixel returns iff its ray length
  // 3.6 / ray_z is within 4 m (the centre does, the corners do not).
  const DepthCamera camera(NoiselessConfig(4.0));
  const World world = World::FromBoxes(BigBounds(), {WallAtX(3.6)});
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), 0.0), nullptr);
  const map::PinholeIntrinsics& k = camera.intrinsics();
  int returns = 0, expected_returns = 0;
  for (int v = 0; v < k.height; ++v) {
    for (int u = 0; u < k.width; ++u) {
      const double xn = (u - k.cx) / k.fx, yn = (v - k.cy) / k.fy;
      const double ray_length = 3.6 * std::sqrt(xn * xn + yn * yn + 1.0);
      const float depth = frame.depth_m[v * k.width + u];
      if (std::abs(ray_length - 4.0) < 1e-9) continue;  // on the edge
      const bool in_range = ray_length < 4.0;
      ASSERT_EQ(depth > 0.0f, in_range) << "u " << u << " v " << v;
      if (in_range) {
        ++expected_returns;
        ++returns;
        ASSERT_NEAR(depth, 3.6, kDepthTol);
      }
    }
  }
  EXPECT_GT(expected_returns, 1000);
  EXPECT_LT(returns, k.width * k.height);
}

TEST(DepthCamera, NoiseHasTheConfiguredStdAndIsSeeded) {
  DepthCamera::Config config;
  config.depth_noise_std_m = 0.05;
  config.depth_noise_quadratic_per_m = 0.0;
  const DepthCamera camera(config);
  const World world = World::FromBoxes(BigBounds(), {WallAtX(2.0)});
  const Eigen::Isometry3d T = CameraPose(V3::Zero(), 0.0);

  std::mt19937_64 rng(7);
  const DepthFrameData frame = camera.Render(world, T, &rng);
  double sum = 0.0, sum2 = 0.0;
  for (float depth : frame.depth_m) {
    ASSERT_GT(depth, 0.0f);
    const double e = depth - 2.0;
    sum += e;
    sum2 += e * e;
  }
  const double n = static_cast<double>(frame.depth_m.size());
  const double mean = sum / n;
  const double std = std::sqrt(sum2 / n - mean * mean);
  EXPECT_NEAR(mean, 0.0, 0.003);  // 19200 samples: sigma of the mean 0.00036
  EXPECT_NEAR(std, 0.05, 0.005);

  std::mt19937_64 same(7), other(8);
  EXPECT_EQ(camera.Render(world, T, &same).depth_m, frame.depth_m);
  EXPECT_NE(camera.Render(world, T, &other).depth_m, frame.depth_m);
  // Consecutive frames from one generator differ.
  EXPECT_NE(camera.Render(world, T, &rng).depth_m, frame.depth_m);
}

TEST(DepthCamera, NoiseGrowsWithTheSquareOfDepth) {
  // sigma(d) = 0.005 + 0.0025 d^2: 0.015 m at 2 m, 0.0275 m at 3 m.
  DepthCamera::Config config;
  const DepthCamera camera(config);
  for (double d : {2.0, 3.0}) {
    const World world = World::FromBoxes(BigBounds(), {WallAtX(d)});
    std::mt19937_64 rng(3);
    const DepthFrameData frame =
        camera.Render(world, CameraPose(V3::Zero(), 0.0), &rng);
    double sum = 0.0, sum2 = 0.0;
    int n = 0;
    for (float depth : frame.depth_m) {
      if (!(depth > 0.0f)) continue;
      const double e = depth - d;
      sum += e;
      sum2 += e * e;
      ++n;
    }
    ASSERT_GT(n, 10000);
    const double mean = sum / n;
    const double std = std::sqrt(sum2 / n - mean * mean);
    const double sigma = 0.005 + 0.0025 * d * d;
    EXPECT_NEAR(std, sigma, 0.05 * sigma) << "depth " << d;
  }
  // Replayed exactly: one N(0, 1) draw per return, scaled by sigma(d).
  const World world = World::FromBoxes(BigBounds(), {WallAtX(2.0)});
  std::mt19937_64 rng(9), replay(9);
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), 0.0), &rng);
  std::normal_distribution<double> unit(0.0, 1.0);
  ASSERT_GT(frame.depth_m[0], 0.0f);
  EXPECT_NEAR(frame.depth_m[0], 2.0 + 0.015 * unit(replay), kDepthTol);
}

TEST(DepthCamera, OneDrawPerReturnInRowMajorOrder) {
  // A wall filling only the left half of the image (y > 0 when looking
  // along +x): the noise sequence goes to the hit pixels in row-major
  // order, no-return pixels draw nothing.
  DepthCamera::Config config;
  config.depth_noise_std_m = 0.02;
  config.depth_noise_quadratic_per_m = 0.0;
  const DepthCamera camera(config);
  const World world =
      World::FromBoxes(BigBounds(), {Box(V3(2, 0, -40), V3(2.2, 40, 40))});
  std::mt19937_64 rng(11);
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3::Zero(), 0.0), &rng);
  std::mt19937_64 replay(11);
  std::normal_distribution<double> noise(0.0, 0.02);
  const int width = camera.intrinsics().width;
  int returns = 0;
  for (size_t i = 0; i < frame.depth_m.size(); ++i) {
    const int u = static_cast<int>(i) % width;
    const bool left = u < width / 2;
    ASSERT_EQ(frame.depth_m[i] > 0.0f, left) << i;
    if (!left) continue;
    ++returns;
    ASSERT_NEAR(frame.depth_m[i], 2.0 + noise(replay), kDepthTol) << i;
  }
  EXPECT_EQ(returns, frame.depth_m.size() / 2);
}

TEST(DepthCamera, NoNoiseWithoutGeneratorOrWithZeroStd) {
  const World world = World::FromBoxes(BigBounds(), {WallAtX(2.0)});
  const Eigen::Isometry3d T = CameraPose(V3::Zero(), 0.0);
  DepthCamera::Config config;  // noise 0.005 + 0.0025 d^2
  for (float depth : DepthCamera(config).Render(world, T, nullptr).depth_m) {
    ASSERT_NEAR(depth, 2.0, kDepthTol);
  }
  config.depth_noise_std_m = 0.0;
  config.depth_noise_quadratic_per_m = 0.0;
  std::mt19937_64 rng(5), untouched(5);
  for (float depth : DepthCamera(config).Render(world, T, &rng).depth_m) {
    ASSERT_NEAR(depth, 2.0, kDepthTol);
  }
  EXPECT_EQ(rng(), untouched());  // no draw was made
}

TEST(DepthCamera, ViewBorrowsTheFrame) {
  const DepthCamera camera(NoiselessConfig(4.0));
  const World world = World::FromBoxes(BigBounds(), {WallAtX(2.0)});
  const DepthFrameData frame =
      camera.Render(world, CameraPose(V3(0, 0, 1), 0.3), nullptr);
  const map::DepthImageView view = frame.View();
  EXPECT_EQ(view.depth_m, frame.depth_m.data());
  EXPECT_EQ(view.depth_mm, nullptr);
  EXPECT_EQ(view.intrinsics.width, 160);
  EXPECT_EQ(view.intrinsics.fx, camera.intrinsics().fx);
  EXPECT_TRUE(frame.T_world_camera.isApprox(CameraPose(V3(0, 0, 1), 0.3)));
}

// Distance from p to the surface of box b, from inside or outside.
double SurfaceDistance(const V3& p, const Box& b) {
  const double outside = b.exteriorDistance(p);
  if (outside > 0.0) return outside;
  return std::min((p - b.min()).minCoeff(), (b.max() - p).minCoeff());
}

TEST(DepthCamera, BackProjectedPointsLieOnTheSurfaces) {
  const std::vector<Box> boxes = {WallAtX(3.0),
                                  Box(V3(1.5, -0.5, 0.5), V3(2, 0, 1.5))};
  const World world = World::FromBoxes(BigBounds(), boxes);
  const DepthCamera camera(NoiselessConfig(8.0));
  const Eigen::Isometry3d T = CameraPose(V3(0, 0, 1), 0.2);
  const DepthFrameData frame = camera.Render(world, T, nullptr);
  ASSERT_EQ(CountReturns(frame), 160 * 120);
  const std::vector<Eigen::Vector3f> cloud = frame.ToPointCloud();
  ASSERT_EQ(cloud.size(), 160u * 120u);
  int on_small_box = 0;
  for (const Eigen::Vector3f& q : cloud) {
    const V3 p = q.cast<double>();
    const double d =
        std::min(SurfaceDistance(p, boxes[0]), SurfaceDistance(p, boxes[1]));
    ASSERT_LT(d, 1e-5) << p.transpose();
    on_small_box += SurfaceDistance(p, boxes[1]) < 1e-5 ? 1 : 0;
  }
  EXPECT_GT(on_small_box, 100);
}

TEST(DepthCamera, CloudAndDepthImageGiveTheSameMap) {
  // Back-projection is the map's (InsertDepthImage): with every pixel
  // returning, the cloud and the image build identical maps.
  const World world = World::FromBoxes(
      BigBounds(), {WallAtX(3.0), Box(V3(1.5, -0.5, 0.5), V3(2, 0, 1.5))});
  const DepthCamera camera(NoiselessConfig(8.0));
  const Eigen::Isometry3d T = CameraPose(V3(0, 0, 1), 0.2);
  std::mt19937_64 rng(2);
  const DepthFrameData frame = camera.Render(world, T, &rng);
  const std::vector<Eigen::Vector3f> cloud = frame.ToPointCloud();
  ASSERT_EQ(cloud.size(), frame.depth_m.size());
  map::OccupancyMapConfig map_config;
  map_config.max_range_m = 8.0;
  // Equal maps from a cloud and a depth image: the ray-cast depth path.
  map_config.depth_integration = map::DepthIntegration::kRaycast;
  absl::StatusOr<map::OccupancyMap> from_image =
      map::OccupancyMap::Create(map_config);
  absl::StatusOr<map::OccupancyMap> from_cloud =
      map::OccupancyMap::Create(map_config);
  ASSERT_TRUE(from_image.ok()) << from_image.status();
  ASSERT_TRUE(from_cloud.ok()) << from_cloud.status();
  ASSERT_TRUE(from_image->InsertDepthImage(frame.View(), T).ok());
  ASSERT_TRUE(from_cloud->InsertPointCloud(cloud, T.translation()).ok());
  int occupied = 0, differ = 0;
  for (double x = -0.45; x < 3.5; x += 0.1) {
    for (double y = -3.95; y < 4.0; y += 0.1) {
      for (double z = -1.45; z < 3.5; z += 0.1) {
        const V3 p(x, y, z);
        const map::CellState a = from_image->State(p);
        differ += a != from_cloud->State(p) ? 1 : 0;
        occupied += a == map::CellState::kOccupied ? 1 : 0;
      }
    }
  }
  EXPECT_EQ(differ, 0);
  EXPECT_GT(occupied, 500);
}

TEST(DepthCamera, SeesGroundTruthVoxels) {
  // Rendering against a real map is fast and returns something.
  v1::Scenario scenario;
  scenario.set_ground_truth_map(BLINDSPOT_MAPS_DIR "/fr_079.bt");
  absl::StatusOr<World> world = World::FromScenario(scenario, "");
  ASSERT_TRUE(world.ok()) << world.status();
  const DepthCamera camera(DepthCamera::Config{});
  std::mt19937_64 rng(1);
  const DepthFrameData frame =
      camera.Render(*world, CameraPose(V3(13.2, -0.35, 1.0), 0.0), &rng);
  // In the corridor most pixels see a wall, floor or ceiling within 4 m.
  EXPECT_GT(CountReturns(frame), 160 * 120 / 2);
}

}  // namespace
}  // namespace blindspot::sim
