// PlannerService over a real in-process server (127.0.0.1:0) and the
// generated stub: every RPC's happy path, and every class of bad input
// answered with its exact code and with the vehicle left as it was.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "tests/server/server_test_util.h"

namespace blindspot::server {
namespace {

using ::testing::HasSubstr;
using testing::PlanRequest;
using testing::State;
using testing::TestServer;
using testing::Vec;
using testing::VehicleSnapshot;
using testing::WallUpdate;
using testing::WallWorldConfig;
using Stub = v1::PlannerService::Stub;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();
const Eigen::Vector3d kStart(0, 0, 1);

// A vehicle in the wall world with one map update (stamp 0) and, when
// `plan`, an active trajectory to (8, 0, 1) planned at stamp 0.
class ServiceTest : public ::testing::Test {
 protected:
  void SetUp() override { Start(ServerOptions{}); }

  void Start(ServerOptions options) {
    server_ = std::make_unique<TestServer>(options);
    ASSERT_TRUE(server_->ok());
  }

  void AddVehicle(const std::string& id, bool plan) {
    ASSERT_TRUE(server_->Create(id, WallWorldConfig()).ok());
    ASSERT_TRUE(server_->UpdateMap(WallUpdate(id, 3.0, kStart, 0.0)).ok());
    if (plan) {
      v1::PlanInitialResponse response;
      grpc::Status s =
          server_->Plan(PlanRequest(id, kStart, 0.0, Vec(8, 0, 1)), &response);
      ASSERT_TRUE(s.ok()) << s.error_message();
      plan_ = response;
    }
  }

  TestServer& s() { return *server_; }

  std::unique_ptr<TestServer> server_;
  v1::PlanInitialResponse plan_;
};

// ------------------------------------------------------------- lifecycle

TEST_F(ServiceTest, CreateIsIdempotentAndNamesTheFirstDifference) {
  v1::CreateVehicleResponse first;
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig(), &first).ok());
  EXPECT_TRUE(first.created());
  EXPECT_EQ(first.vehicle().vehicle_id(), "uav1");
  // Every field of the effective config is set; bounds as requested.
  EXPECT_EQ(first.vehicle().config().map().bounds_m().max_m().x(), 12);
  EXPECT_TRUE(first.vehicle().config().limits().has_max_speed_mps());

  v1::CreateVehicleResponse again;
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig(), &again).ok());
  EXPECT_FALSE(again.created());
  EXPECT_TRUE(testing::SameMessage(first.vehicle(), again.vehicle()));

  // The effective config counts: spelling out a default is the same config.
  v1::VehicleConfig explicit_default = WallWorldConfig();
  explicit_default.mutable_limits()->set_max_speed_mps(
      first.vehicle().config().limits().max_speed_mps());
  ASSERT_TRUE(s().Create("uav1", explicit_default, &again).ok());
  EXPECT_FALSE(again.created());

  v1::VehicleConfig different = WallWorldConfig();
  different.mutable_limits()->set_max_speed_mps(2.5);
  grpc::Status status = s().Create("uav1", different);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::ALREADY_EXISTS);
  EXPECT_THAT(status.error_message(), HasSubstr("limits.max_speed_mps"));
  EXPECT_EQ(s().server().num_vehicles(), 1);
}

TEST_F(ServiceTest, CreateRejectsBadIdsAndConfigs) {
  for (const std::string& id :
       {std::string(), std::string("has space"), std::string("slash/no"),
        std::string(129, 'a'), std::string("caf\xc3\xa9"), std::string("."),
        std::string("..")}) {
    grpc::Status status = s().Create(id, WallWorldConfig());
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << id;
    EXPECT_THAT(status.error_message(), HasSubstr("vehicle_id"));
  }
  EXPECT_TRUE(s().Create(std::string(128, 'a'), WallWorldConfig()).ok());
  EXPECT_TRUE(s().Create("A-z_0.9", WallWorldConfig()).ok());

  v1::VehicleConfig bad = WallWorldConfig();
  bad.mutable_map()->set_resolution_m(-0.1);
  grpc::Status status = s().Create("bad", bad);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("config.map.resolution_m"));
  bad = WallWorldConfig();
  bad.mutable_limits()->set_max_speed_mps(kNaN);
  status = s().Create("bad", bad);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("limits.max_speed_mps"));
  EXPECT_EQ(s().server().num_vehicles(), 2);
}

TEST_F(ServiceTest, TooManyVehiclesIsResourceExhausted) {
  ServerOptions options;
  options.max_vehicles = 2;
  Start(options);
  ASSERT_TRUE(s().Create("a", WallWorldConfig()).ok());
  ASSERT_TRUE(s().Create("b", WallWorldConfig()).ok());
  grpc::Status status = s().Create("c", WallWorldConfig());
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(status.error_message(), HasSubstr("max_vehicles"));
  // An existing one is still idempotent at the limit.
  EXPECT_TRUE(s().Create("a", WallWorldConfig()).ok());
  v1::DeleteVehicleRequest del;
  del.set_vehicle_id("a");
  v1::DeleteVehicleResponse deleted;
  ASSERT_TRUE(s().Call(&Stub::DeleteVehicle, del, &deleted).ok());
  EXPECT_TRUE(s().Create("c", WallWorldConfig()).ok());
  EXPECT_EQ(s().server().num_vehicles(), 2);
}

TEST_F(ServiceTest, UnknownVehicleIsNotFoundForEveryCall) {
  const std::string kNotFound = "vehicle 'ghost' not found";
  v1::Vehicle vehicle;
  grpc::Status status = s().Get("ghost", &vehicle);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_THAT(status.error_message(), HasSubstr(kNotFound));

  v1::UpdateVehicleConfigRequest update;
  update.set_vehicle_id("ghost");
  EXPECT_EQ(s().Call(&Stub::UpdateVehicleConfig, update, &vehicle).error_code(),
            grpc::StatusCode::NOT_FOUND);
  v1::DeleteVehicleRequest del;
  del.set_vehicle_id("ghost");
  v1::DeleteVehicleResponse deleted;
  EXPECT_EQ(s().Call(&Stub::DeleteVehicle, del, &deleted).error_code(),
            grpc::StatusCode::NOT_FOUND);
  status = s().UpdateMap(WallUpdate("ghost", 3.0, kStart, 0.0));
  EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_THAT(status.error_message(), HasSubstr(kNotFound));
  EXPECT_EQ(
      s().Plan(PlanRequest("ghost", kStart, 0, Vec(8, 0, 1))).error_code(),
      grpc::StatusCode::NOT_FOUND);
  v1::ClassifyOcclusionRequest classify;
  classify.set_vehicle_id("ghost");
  *classify.mutable_state() = State(kStart, 0);
  v1::ClassifyOcclusionResponse classified;
  EXPECT_EQ(
      s().Call(&Stub::ClassifyOcclusion, classify, &classified).error_code(),
      grpc::StatusCode::NOT_FOUND);
  v1::GetBestCandidateRequest best;
  best.set_vehicle_id("ghost");
  *best.mutable_state() = State(kStart, 0);
  v1::GetBestCandidateResponse decided;
  EXPECT_EQ(s().Call(&Stub::GetBestCandidate, best, &decided).error_code(),
            grpc::StatusCode::NOT_FOUND);
  v1::StepRequest step;
  step.set_vehicle_id("ghost");
  *step.mutable_state() = State(kStart, 0);
  EXPECT_EQ(s().Step(step).error_code(), grpc::StatusCode::NOT_FOUND);
  std::string bytes;
  EXPECT_EQ(s().ExportMap("ghost", &bytes).error_code(),
            grpc::StatusCode::NOT_FOUND);
  v1::ImportMapRequest import;
  import.set_vehicle_id("ghost");
  import.set_data("x");
  v1::ImportMapResponse imported;
  EXPECT_EQ(s().ImportMap({import}, &imported).error_code(),
            grpc::StatusCode::NOT_FOUND);
}

TEST_F(ServiceTest, GetVehicleReportsStatusAndHistory) {
  AddVehicle("uav1", /*plan=*/true);
  v1::Vehicle vehicle;
  ASSERT_TRUE(s().Get("uav1", &vehicle).ok());
  EXPECT_EQ(vehicle.vehicle_id(), "uav1");
  EXPECT_TRUE(vehicle.status().has_trajectory());
  EXPECT_EQ(vehicle.status().trajectory_id(),
            plan_.trajectory().trajectory_id());
  EXPECT_GT(vehicle.status().map_revision(), 0u);
  EXPECT_EQ(vehicle.status().counters().plans(), 1);
  EXPECT_EQ(vehicle.history_size(), 0);  // history_limit 0: none

  ASSERT_TRUE(s().Get("uav1", &vehicle, /*history_limit=*/10).ok());
  ASSERT_EQ(vehicle.history_size(), 1);
  EXPECT_EQ(vehicle.history(0).kind(), v1::DECISION_KIND_PLAN_INITIAL);
  EXPECT_EQ(vehicle.history(0).stamp_s(), 0.0);

  v1::GetVehicleRequest bad;
  bad.set_vehicle_id("uav1");
  bad.set_history_limit(-1);
  grpc::Status status = s().Call(&Stub::GetVehicle, bad, &vehicle);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("history_limit"));
}

TEST_F(ServiceTest, ListVehiclesIsSorted) {
  for (const char* id : {"charlie", "alpha", "bravo"}) {
    ASSERT_TRUE(s().Create(id, WallWorldConfig()).ok());
  }
  v1::ListVehiclesResponse list;
  ASSERT_TRUE(
      s().Call(&Stub::ListVehicles, v1::ListVehiclesRequest(), &list).ok());
  ASSERT_EQ(list.vehicles_size(), 3);
  EXPECT_EQ(list.vehicles(0).vehicle_id(), "alpha");
  EXPECT_EQ(list.vehicles(1).vehicle_id(), "bravo");
  EXPECT_EQ(list.vehicles(2).vehicle_id(), "charlie");
  EXPECT_TRUE(list.vehicles(0).config().has_map());
}

TEST_F(ServiceTest, UpdateVehicleConfigMergesSetFieldsOnly) {
  AddVehicle("uav1", /*plan=*/true);
  VehicleSnapshot before = s().Snapshot("uav1");

  v1::UpdateVehicleConfigRequest map_change;
  map_change.set_vehicle_id("uav1");
  map_change.mutable_config()->mutable_map()->set_resolution_m(0.2);
  v1::Vehicle vehicle;
  grpc::Status status =
      s().Call(&Stub::UpdateVehicleConfig, map_change, &vehicle);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("map.resolution_m"));
  s().ExpectUnchanged("uav1", before, "map change");

  v1::UpdateVehicleConfigRequest range_change;  // also the map's range
  range_change.set_vehicle_id("uav1");
  range_change.mutable_config()->mutable_sensor()->set_range_m(5.0);
  status = s().Call(&Stub::UpdateVehicleConfig, range_change, &vehicle);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("sensor.range_m"));

  v1::UpdateVehicleConfigRequest invalid;
  invalid.set_vehicle_id("uav1");
  invalid.mutable_config()->mutable_limits()->set_max_speed_mps(-1);
  invalid.mutable_config()->mutable_occlusion()->set_t_m_s(0.05);
  status = s().Call(&Stub::UpdateVehicleConfig, invalid, &vehicle);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("limits.max_speed_mps"));
  s().ExpectUnchanged("uav1", before, "invalid update");

  v1::UpdateVehicleConfigRequest update;
  update.set_vehicle_id("uav1");
  update.mutable_config()->mutable_limits()->set_max_speed_mps(3.0);
  update.mutable_config()->mutable_replan()->set_goal_tolerance_m(0.75);
  ASSERT_TRUE(s().Call(&Stub::UpdateVehicleConfig, update, &vehicle).ok());
  EXPECT_EQ(vehicle.config().limits().max_speed_mps(), 3.0);
  EXPECT_EQ(vehicle.config().replan().goal_tolerance_m(), 0.75);
  // Everything else as it was; the trajectory is kept.
  v1::VehicleConfig expected = before.vehicle.config();
  expected.mutable_limits()->set_max_speed_mps(3.0);
  expected.mutable_replan()->set_goal_tolerance_m(0.75);
  EXPECT_TRUE(testing::SameMessage(vehicle.config(), expected))
      << vehicle.config().ShortDebugString();
  EXPECT_EQ(vehicle.status().trajectory_id(),
            before.vehicle.status().trajectory_id());
  v1::Vehicle got;
  ASSERT_TRUE(s().Get("uav1", &got).ok());
  EXPECT_TRUE(testing::SameMessage(got.config(), expected));
}

TEST_F(ServiceTest, DeleteVehicle) {
  AddVehicle("uav1", /*plan=*/false);
  v1::DeleteVehicleRequest del;
  del.set_vehicle_id("uav1");
  v1::DeleteVehicleResponse deleted;
  ASSERT_TRUE(s().Call(&Stub::DeleteVehicle, del, &deleted).ok());
  EXPECT_EQ(s().server().num_vehicles(), 0);
  v1::Vehicle vehicle;
  EXPECT_EQ(s().Get("uav1", &vehicle).error_code(),
            grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(s().Call(&Stub::DeleteVehicle, del, &deleted).error_code(),
            grpc::StatusCode::NOT_FOUND);
  // Created anew: a fresh vehicle (no map, no trajectory).
  v1::CreateVehicleResponse created;
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig(), &created).ok());
  EXPECT_TRUE(created.created());
  EXPECT_EQ(created.vehicle().status().map_revision(), 0u);
  EXPECT_FALSE(created.vehicle().status().has_trajectory());
}

// --------------------------------------------------------------- routing

TEST_F(ServiceTest, RoutingHeaderMustMatchTheVehicle) {
  AddVehicle("uav1", /*plan=*/false);
  v1::Vehicle vehicle;
  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav1");
  EXPECT_TRUE(s().Call(&Stub::GetVehicle, get, &vehicle, "uav1").ok());
  grpc::Status status = s().Call(&Stub::GetVehicle, get, &vehicle, "uav2");
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("x-blindspot-vehicle"));
  EXPECT_THAT(status.error_message(), HasSubstr("'uav2'"));
  EXPECT_THAT(status.error_message(), HasSubstr("'uav1'"));

  VehicleSnapshot before = s().Snapshot("uav1");
  v1::UpdateMapResponse updated;
  status = s().Call(&Stub::UpdateMap, WallUpdate("uav1", 3.5, kStart, 1.0),
                    &updated, "uav2");
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  s().ExpectUnchanged("uav1", before, "header mismatch");

  v1::CreateVehicleRequest create;
  create.set_vehicle_id("uav3");
  v1::CreateVehicleResponse created;
  EXPECT_EQ(
      s().Call(&Stub::CreateVehicle, create, &created, "uav4").error_code(),
      grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_EQ(s().server().num_vehicles(), 1);
}

TEST_F(ServiceTest, RequiredRoutingHeader) {
  ServerOptions options;
  options.require_routing_header = true;
  Start(options);
  v1::CreateVehicleRequest create;
  create.set_vehicle_id("uav1");
  v1::CreateVehicleResponse created;
  grpc::Status status = s().Call(&Stub::CreateVehicle, create, &created);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("x-blindspot-vehicle"));
  EXPECT_TRUE(s().Call(&Stub::CreateVehicle, create, &created, "uav1").ok());
}

// ------------------------------------------------------------- map input

TEST_F(ServiceTest, UpdateMapFusesACloud) {
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig()).ok());
  v1::UpdateMapResponse first;
  v1::UpdateMapRequest request = WallUpdate("uav1", 3.0, kStart, 0.0);
  const auto called = std::chrono::steady_clock::now();
  ASSERT_TRUE(s().UpdateMap(request, &first).ok());
  const double call_ms = std::chrono::duration<double, std::milli>(
                             std::chrono::steady_clock::now() - called)
                             .count();
  EXPECT_EQ(first.update().stats().points_in(),
            request.point_cloud().points_xyz_m_size() / 3);
  EXPECT_GT(first.update().stats().rays(), 0);
  EXPECT_GT(first.update().stats().occupied_updates(), 0);
  EXPECT_GT(first.update().stats().free_updates(), 0);
  EXPECT_GT(first.update().map_revision(), 0u);
  // The server's queue and compute times lie within the call the client
  // timed around them.
  EXPECT_GT(first.timing().compute_ms(), 0.0);
  EXPECT_LE(first.timing().queue_ms() + first.timing().compute_ms(), call_ms);
  v1::UpdateMapResponse second;
  ASSERT_TRUE(
      s().UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.5), &second).ok());
  EXPECT_GT(second.update().map_revision(), first.update().map_revision());
  v1::Vehicle vehicle;
  ASSERT_TRUE(s().Get("uav1", &vehicle).ok());
  EXPECT_EQ(vehicle.status().map_revision(), second.update().map_revision());
}

TEST_F(ServiceTest, UpdateMapFusesADepthImage) {
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig()).ok());
  v1::UpdateMapRequest request;
  request.set_vehicle_id("uav1");
  request.set_stamp_s(0.0);
  v1::DepthImage* image = request.mutable_depth_image();
  image->mutable_intrinsics()->set_width(16);
  image->mutable_intrinsics()->set_height(12);
  image->mutable_intrinsics()->set_fx(8);
  image->mutable_intrinsics()->set_fy(8);
  image->mutable_intrinsics()->set_cx(7.5);
  image->mutable_intrinsics()->set_cy(5.5);
  image->set_encoding(v1::DEPTH_ENCODING_UINT16_MM);
  std::string data;
  for (int i = 0; i < 16 * 12; ++i) {
    const uint16_t mm = 2500;  // little-endian
    data.push_back(static_cast<char>(mm & 0xff));
    data.push_back(static_cast<char>(mm >> 8));
  }
  image->set_data(data);
  // Optical frame looking along +x: z_opt = x, x_opt = -y, y_opt = -z.
  Eigen::Matrix3d R;
  R << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  const Eigen::Quaterniond q(R);
  *image->mutable_camera_pose()->mutable_position_m() = Vec(0, 0, 1);
  image->mutable_camera_pose()->mutable_orientation()->set_w(q.w());
  image->mutable_camera_pose()->mutable_orientation()->set_x(q.x());
  image->mutable_camera_pose()->mutable_orientation()->set_y(q.y());
  image->mutable_camera_pose()->mutable_orientation()->set_z(q.z());
  v1::UpdateMapResponse response;
  grpc::Status status = s().UpdateMap(request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(response.update().stats().points_in(), 16 * 12);
  EXPECT_GT(response.update().stats().occupied_updates(), 0);

  // The bad depth images, each rejected with nothing applied.
  VehicleSnapshot before = s().Snapshot("uav1");
  struct Case {
    const char* name;
    void (*spoil)(v1::DepthImage*);
    const char* field;
  };
  const Case cases[] = {
      {"data size", [](v1::DepthImage* d) { d->mutable_data()->pop_back(); },
       "depth_image.data"},
      {"intrinsics size",
       [](v1::DepthImage* d) { d->mutable_intrinsics()->set_width(15); },
       "depth_image.data"},
      {"zero size",
       [](v1::DepthImage* d) { d->mutable_intrinsics()->set_height(0); },
       "depth_image.intrinsics"},
      {"focal length",
       [](v1::DepthImage* d) { d->mutable_intrinsics()->set_fx(kNaN); },
       "depth_image.intrinsics.fx"},
      {"principal point",
       [](v1::DepthImage* d) { d->mutable_intrinsics()->set_cy(-1); },
       "depth_image.intrinsics.cy"},
      {"encoding",
       [](v1::DepthImage* d) {
         d->set_encoding(v1::DEPTH_ENCODING_UNSPECIFIED);
       },
       "depth_image.encoding"},
      {"zero quaternion",
       [](v1::DepthImage* d) {
         v1::Quaternion* q = d->mutable_camera_pose()->mutable_orientation();
         q->set_w(0);
         q->set_x(0);
         q->set_y(0);
         q->set_z(0);
       },
       "depth_image.camera_pose.orientation"},
      {"position",
       [](v1::DepthImage* d) {
         d->mutable_camera_pose()->mutable_position_m()->set_y(kInf);
       },
       "depth_image.camera_pose.position_m"},
  };
  for (const Case& c : cases) {
    v1::UpdateMapRequest bad = request;
    bad.set_stamp_s(1.0);
    c.spoil(bad.mutable_depth_image());
    status = s().UpdateMap(bad);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT)
        << c.name;
    EXPECT_THAT(status.error_message(), HasSubstr(c.field)) << c.name;
    s().ExpectUnchanged("uav1", before, c.name);
  }
}

TEST_F(ServiceTest, BadCloudsChangeNothing) {
  ServerOptions options;
  options.max_points_per_frame = 1000;
  Start(options);
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig()).ok());
  v1::UpdateMapRequest good;
  good.set_vehicle_id("uav1");
  good.set_stamp_s(1.0);
  for (int i = 0; i < 50; ++i) {
    good.mutable_point_cloud()->add_points_xyz_m(3.01f);
    good.mutable_point_cloud()->add_points_xyz_m(-1.0f + 0.04f * i);
    good.mutable_point_cloud()->add_points_xyz_m(1.0f);
  }
  *good.mutable_point_cloud()->mutable_sensor_origin_m() = Vec(0, 0, 1);
  ASSERT_TRUE(s().UpdateMap(good).ok());
  VehicleSnapshot before = s().Snapshot("uav1");

  struct Case {
    const char* name;
    v1::UpdateMapRequest request;
    grpc::StatusCode code;
    const char* field;
  };
  std::vector<Case> cases;
  auto with = [&](const char* name, grpc::StatusCode code, const char* field,
                  auto spoil) {
    v1::UpdateMapRequest r = good;
    r.set_stamp_s(2.0);
    spoil(&r);
    cases.push_back({name, r, code, field});
  };
  with("NaN point", grpc::StatusCode::INVALID_ARGUMENT,
       "point_cloud.points_xyz_m[", [](v1::UpdateMapRequest* r) {
         r->mutable_point_cloud()->set_points_xyz_m(
             40, std::numeric_limits<float>::quiet_NaN());
       });
  with("inf point", grpc::StatusCode::INVALID_ARGUMENT,
       "point_cloud.points_xyz_m[", [](v1::UpdateMapRequest* r) {
         r->mutable_point_cloud()->set_points_xyz_m(
             149, std::numeric_limits<float>::infinity());
       });
  with("NaN origin", grpc::StatusCode::INVALID_ARGUMENT,
       "point_cloud.sensor_origin_m", [](v1::UpdateMapRequest* r) {
         r->mutable_point_cloud()->mutable_sensor_origin_m()->set_z(kNaN);
       });
  with("empty cloud", grpc::StatusCode::INVALID_ARGUMENT, "point_cloud",
       [](v1::UpdateMapRequest* r) {
         r->mutable_point_cloud()->clear_points_xyz_m();
       });
  with("not triples", grpc::StatusCode::INVALID_ARGUMENT, "point_cloud",
       [](v1::UpdateMapRequest* r) {
         r->mutable_point_cloud()->add_points_xyz_m(1.0f);
       });
  with("too many points", grpc::StatusCode::OUT_OF_RANGE, "point_cloud",
       [](v1::UpdateMapRequest* r) {
         for (int i = 0; i < 3 * 1000; ++i) {
           r->mutable_point_cloud()->add_points_xyz_m(1.0f);
         }
       });
  with("no sensor data", grpc::StatusCode::INVALID_ARGUMENT, "sensor",
       [](v1::UpdateMapRequest* r) { r->clear_point_cloud(); });
  with("NaN stamp", grpc::StatusCode::INVALID_ARGUMENT, "stamp_s",
       [](v1::UpdateMapRequest* r) { r->set_stamp_s(kNaN); });
  with("stamp backwards", grpc::StatusCode::FAILED_PRECONDITION, "stamp",
       [](v1::UpdateMapRequest* r) { r->set_stamp_s(0.5); });
  for (const Case& c : cases) {
    grpc::Status status = s().UpdateMap(c.request);
    EXPECT_EQ(status.error_code(), c.code)
        << c.name << ": " << status.error_message();
    EXPECT_THAT(status.error_message(), HasSubstr(c.field)) << c.name;
    s().ExpectUnchanged("uav1", before, c.name);
  }
  // A cloud of exactly the limit is accepted.
  v1::UpdateMapRequest at_limit = good;
  at_limit.set_stamp_s(3.0);
  at_limit.mutable_point_cloud()->clear_points_xyz_m();
  for (int i = 0; i < 1000; ++i) {
    at_limit.mutable_point_cloud()->add_points_xyz_m(3.01f);
    at_limit.mutable_point_cloud()->add_points_xyz_m(0.001f * i);
    at_limit.mutable_point_cloud()->add_points_xyz_m(1.0f);
  }
  EXPECT_TRUE(s().UpdateMap(at_limit).ok());
}

// -------------------------------------------------------------- planning

TEST_F(ServiceTest, PlanInitialReturnsTheActiveTrajectory) {
  AddVehicle("uav1", /*plan=*/true);
  const v1::Trajectory& t = plan_.trajectory();
  EXPECT_GT(t.trajectory_id(), 0u);
  EXPECT_EQ(t.start_stamp_s(), 0.0);
  EXPECT_GT(t.duration_s(), 0.0);
  ASSERT_GT(t.segments_size(), 0);
  ASSERT_GE(t.samples_size(), 2);
  EXPECT_EQ(t.samples(0).t_s(), 0.0);
  EXPECT_NEAR(t.samples(1).t_s(), 0.1, 1e-12);
  EXPECT_EQ(t.samples(t.samples_size() - 1).t_s(), t.duration_s());
  // It starts at the vehicle.
  EXPECT_NEAR(t.samples(0).position_m().x(), 0.0, 0.3);
  EXPECT_NEAR(t.samples(0).position_m().z(), 1.0, 0.3);
  EXPECT_GT(plan_.plan().guide_path_m_size(), 0);
  EXPECT_GT(plan_.timing().compute_ms(), 0.0);
  bool has_plan_stage = false;
  for (const v1::StageTime& stage : plan_.timing().stages()) {
    has_plan_stage |= stage.stage() == "plan";
  }
  EXPECT_TRUE(has_plan_stage);

  // Planning again replaces it with a new id.
  v1::PlanInitialResponse again;
  ASSERT_TRUE(
      s().Plan(PlanRequest("uav1", kStart, 0.5, Vec(8, 1, 1), 0), &again).ok());
  EXPECT_NE(again.trajectory().trajectory_id(), t.trajectory_id());
  EXPECT_EQ(again.trajectory().samples_size(), 0);  // none asked for
  v1::Vehicle vehicle;
  ASSERT_TRUE(s().Get("uav1", &vehicle).ok());
  EXPECT_EQ(vehicle.status().trajectory_id(),
            again.trajectory().trajectory_id());
}

TEST_F(ServiceTest, BadPlanRequestsKeepThePreviousTrajectory) {
  AddVehicle("uav1", /*plan=*/true);
  VehicleSnapshot before = s().Snapshot("uav1");
  struct Case {
    const char* name;
    v1::PlanInitialRequest request;
    grpc::StatusCode code;
    const char* text;
  };
  const v1::PlanInitialRequest good =
      PlanRequest("uav1", kStart, 1.0, Vec(8, 0, 1));
  std::vector<Case> cases;
  auto with = [&](const char* name, grpc::StatusCode code, const char* text,
                  auto spoil) {
    v1::PlanInitialRequest r = good;
    spoil(&r);
    cases.push_back({name, r, code, text});
  };
  with("goal outside bounds", grpc::StatusCode::OUT_OF_RANGE,
       "outside the map bounds",
       [](v1::PlanInitialRequest* r) { r->mutable_goal_m()->set_x(20); });
  with("goal above bounds", grpc::StatusCode::OUT_OF_RANGE, "goal_m",
       [](v1::PlanInitialRequest* r) { r->mutable_goal_m()->set_z(3.5); });
  with("NaN goal", grpc::StatusCode::INVALID_ARGUMENT, "goal_m",
       [](v1::PlanInitialRequest* r) { r->mutable_goal_m()->set_y(kNaN); });
  with("NaN position", grpc::StatusCode::INVALID_ARGUMENT, "state.position_m",
       [](v1::PlanInitialRequest* r) {
         r->mutable_state()->mutable_position_m()->set_x(kNaN);
       });
  with("inf velocity", grpc::StatusCode::INVALID_ARGUMENT, "state.velocity_mps",
       [](v1::PlanInitialRequest* r) {
         r->mutable_state()->mutable_velocity_mps()->set_y(-kInf);
       });
  with(
      "NaN yaw", grpc::StatusCode::INVALID_ARGUMENT, "state.yaw_rad",
      [](v1::PlanInitialRequest* r) { r->mutable_state()->set_yaw_rad(kNaN); });
  with("no state", grpc::StatusCode::INVALID_ARGUMENT, "state",
       [](v1::PlanInitialRequest* r) { r->clear_state(); });
  with("negative sample interval", grpc::StatusCode::INVALID_ARGUMENT,
       "sample_interval_s",
       [](v1::PlanInitialRequest* r) { r->set_sample_interval_s(-0.1); });
  with(
      "stamp backwards", grpc::StatusCode::FAILED_PRECONDITION, "stamp",
      [](v1::PlanInitialRequest* r) { r->mutable_state()->set_stamp_s(-1.0); });
  with("start in the wall", grpc::StatusCode::FAILED_PRECONDITION, "",
       [](v1::PlanInitialRequest* r) {
         *r->mutable_state()->mutable_position_m() = Vec(3.05, 0, 1);
       });
  for (const Case& c : cases) {
    grpc::Status status = s().Plan(c.request);
    EXPECT_EQ(status.error_code(), c.code)
        << c.name << ": " << status.error_message();
    EXPECT_THAT(status.error_message(), HasSubstr(c.text)) << c.name;
    s().ExpectUnchanged("uav1", before, c.name);
  }
}

TEST_F(ServiceTest, ClassifyAndGetBestCandidate) {
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig()).ok());
  v1::ClassifyOcclusionRequest classify;
  classify.set_vehicle_id("uav1");
  *classify.mutable_state() = State(kStart, 0.0);
  v1::ClassifyOcclusionResponse classified;
  grpc::Status status =
      s().Call(&Stub::ClassifyOcclusion, classify, &classified);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("PlanInitial"));
  v1::GetBestCandidateRequest best;
  best.set_vehicle_id("uav1");
  *best.mutable_state() = State(kStart, 0.0);
  v1::GetBestCandidateResponse decided;
  EXPECT_EQ(s().Call(&Stub::GetBestCandidate, best, &decided).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);

  ASSERT_TRUE(s().UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());
  ASSERT_TRUE(
      s().Plan(PlanRequest("uav1", kStart, 0.0, Vec(8, 0, 1)), &plan_).ok());
  const v1::Trajectory& t = plan_.trajectory();
  classify.mutable_state()->CopyFrom(testing::StateAt(t, t.samples(1)));
  status = s().Call(&Stub::ClassifyOcclusion, classify, &classified);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_NE(classified.occlusion().occlusion_class(),
            v1::OCCLUSION_CLASS_UNSPECIFIED);
  EXPECT_NE(classified.occlusion().reason(), v1::DETECTION_REASON_UNSPECIFIED);
  EXPECT_EQ(classified.trajectory_start_stamp_s(), t.start_stamp_s());
  EXPECT_EQ(classified.candidates_created(),
            classified.candidates().candidates_size() > 0);
  if (classified.occlusion().occlusion_class() != v1::OCCLUSION_CLASS_FREE &&
      !classified.candidates_created()) {
    EXPECT_FALSE(classified.note().empty());
  }

  best.mutable_state()->CopyFrom(testing::StateAt(t, t.samples(2)));
  best.set_sample_interval_s(0.1);
  status = s().Call(&Stub::GetBestCandidate, best, &decided);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_NE(decided.decision().kind(), v1::SWITCH_KIND_UNSPECIFIED);
  EXPECT_EQ(decided.has_candidates(), classified.candidates_created());
  EXPECT_GT(decided.trajectory().segments_size(), 0);
  EXPECT_GT(decided.trajectory().samples_size(), 0);
  v1::Vehicle vehicle;
  ASSERT_TRUE(s().Get("uav1", &vehicle).ok());
  EXPECT_EQ(vehicle.status().trajectory_id(),
            decided.trajectory().trajectory_id());

  // Bad state: rejected with nothing changed.
  VehicleSnapshot before = s().Snapshot("uav1");
  best.mutable_state()->mutable_acceleration_mps2()->set_z(kNaN);
  status = s().Call(&Stub::GetBestCandidate, best, &decided);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("state.acceleration_mps2"));
  classify.mutable_state()->set_stamp_s(0.05);  // before the last state
  status = s().Call(&Stub::ClassifyOcclusion, classify, &classified);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  s().ExpectUnchanged("uav1", before, "bad classify / decide");
}

TEST_F(ServiceTest, StepRunsTheCycle) {
  ASSERT_TRUE(s().Create("uav1", WallWorldConfig()).ok());
  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = State(kStart, 0.0);
  grpc::Status status = s().Step(step);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);

  ASSERT_TRUE(s().UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());
  ASSERT_TRUE(
      s().Plan(PlanRequest("uav1", kStart, 0.0, Vec(8, 0, 1)), &plan_).ok());
  const v1::Trajectory& t = plan_.trajectory();
  const v1::VehicleState at = testing::StateAt(t, t.samples(1));
  const Eigen::Vector3d p(at.position_m().x(), at.position_m().y(),
                          at.position_m().z());
  *step.mutable_state() = at;
  *step.mutable_point_cloud() = testing::WallCloud(3.0, p);
  step.set_sample_interval_s(0.05);
  v1::StepResponse response;
  status = s().Step(step, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_TRUE(response.has_map_update());
  EXPECT_GT(response.map_update().stats().rays(), 0);
  EXPECT_GT(response.trajectory().segments_size(), 0);
  EXPECT_GT(response.trajectory().samples_size(), 0);
  EXPECT_GE(response.counters().plans(), 1);
  bool has_stages[2] = {false, false};
  for (const v1::StageTime& stage : response.timing().stages()) {
    has_stages[0] |= stage.stage() == "update_map";
    has_stages[1] |= stage.stage() == "step";
  }
  EXPECT_TRUE(has_stages[0] && has_stages[1]);
  v1::Vehicle vehicle;
  ASSERT_TRUE(s().Get("uav1", &vehicle, 1000).ok());
  EXPECT_EQ(vehicle.status().trajectory_id(),
            response.trajectory().trajectory_id());
  EXPECT_EQ(vehicle.status().map_revision(),
            response.map_update().map_revision());
  EXPECT_EQ(vehicle.status().candidates_live(), response.has_candidates());
  // The step's decisions are the newest of the history.
  ASSERT_GE(vehicle.history_size(), response.decisions_size());
  for (int i = 0; i < response.decisions_size(); ++i) {
    EXPECT_TRUE(testing::SameMessage(
        response.decisions(i), vehicle.history(vehicle.history_size() -
                                               response.decisions_size() + i)));
  }

  // Without sensor data: no map update.
  v1::StepRequest bare;
  bare.set_vehicle_id("uav1");
  *bare.mutable_state() = testing::StateAt(t, t.samples(2));
  ASSERT_TRUE(s().Step(bare, &response).ok());
  EXPECT_FALSE(response.has_map_update());

  // Bad steps change nothing: not even the map update of a step whose
  // state is refused.
  VehicleSnapshot before = s().Snapshot("uav1");
  v1::StepRequest backwards = step;  // stamp 0.1 < 0.2, valid cloud
  status = s().Step(backwards);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("stamp"));
  s().ExpectUnchanged("uav1", before, "step backwards with a cloud");
  v1::StepRequest nan_cloud = step;
  nan_cloud.mutable_state()->set_stamp_s(0.3);
  nan_cloud.mutable_point_cloud()->set_points_xyz_m(
      4, std::numeric_limits<float>::quiet_NaN());
  status = s().Step(nan_cloud);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("point_cloud.points_xyz_m"));
  s().ExpectUnchanged("uav1", before, "step with a NaN point");
  v1::StepRequest nan_state = step;
  nan_state.mutable_state()->set_stamp_s(0.3);
  nan_state.mutable_state()->mutable_velocity_mps()->set_x(kNaN);
  EXPECT_EQ(s().Step(nan_state).error_code(),
            grpc::StatusCode::INVALID_ARGUMENT);
  s().ExpectUnchanged("uav1", before, "step with a NaN velocity");
}

// ------------------------------------------------------------------ maps

TEST_F(ServiceTest, ExportMapInChunksAndImportItElsewhere) {
  AddVehicle("src", /*plan=*/false);
  std::string whole;
  std::vector<v1::MapChunk> chunks;
  ASSERT_TRUE(s().ExportMap("src", &whole, 0, &chunks).ok());
  ASSERT_EQ(chunks.size(), 1u);  // well below 1 MiB
  ASSERT_GT(whole.size(), 0u);
  v1::Vehicle src;
  ASSERT_TRUE(s().Get("src", &src).ok());
  EXPECT_EQ(chunks[0].map_revision(), src.status().map_revision());
  EXPECT_EQ(chunks[0].total_bytes(), whole.size());

  std::string chunked;
  chunks.clear();
  ASSERT_TRUE(s().ExportMap("src", &chunked, 100, &chunks).ok());
  EXPECT_EQ(chunked, whole);
  EXPECT_EQ(chunks.size(), (whole.size() + 99) / 100);
  for (const v1::MapChunk& c : chunks) {
    EXPECT_LE(c.data().size(), 100u);
    EXPECT_EQ(c.total_bytes(), whole.size());
    EXPECT_EQ(c.map_revision(), src.status().map_revision());
  }

  // Import into a vehicle with the same map config, in 3 pieces, the id
  // only in the first.
  AddVehicle("dst", /*plan=*/true);
  const uint64_t dst_trajectory = plan_.trajectory().trajectory_id();
  std::vector<v1::ImportMapRequest> messages(3);
  messages[0].set_vehicle_id("dst");
  const size_t third = whole.size() / 3;
  messages[0].set_data(whole.substr(0, third));
  messages[1].set_data(whole.substr(third, third));
  messages[2].set_data(whole.substr(2 * third));
  v1::ImportMapResponse imported;
  grpc::Status status = s().ImportMap(messages, &imported);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(imported.bytes_received(), whole.size());
  EXPECT_GT(imported.occupied_cells(), 0u);
  std::string dst_bytes;
  ASSERT_TRUE(s().ExportMap("dst", &dst_bytes).ok());
  EXPECT_TRUE(dst_bytes == whole) << "round trip changed the map";
  v1::Vehicle dst;
  ASSERT_TRUE(s().Get("dst", &dst).ok());
  EXPECT_EQ(dst.status().map_revision(), imported.map_revision());
  EXPECT_EQ(dst.status().trajectory_id(), dst_trajectory);  // kept
}

TEST_F(ServiceTest, BadImportsChangeNothing) {
  ServerOptions options;
  options.max_import_bytes = 4096;
  Start(options);
  AddVehicle("uav1", /*plan=*/true);
  VehicleSnapshot before = s().Snapshot("uav1");
  ASSERT_LT(before.map_bt.size(), 4096u);

  auto message = [](const std::string& id, const std::string& data) {
    v1::ImportMapRequest m;
    m.set_vehicle_id(id);
    m.set_data(data);
    return m;
  };
  v1::ImportMapResponse response;
  grpc::Status status =
      s().ImportMap({message("uav1", "not an octree at all")}, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("data is not an OctoMap .bt"));
  s().ExpectUnchanged("uav1", before, "garbage");

  // A truncated .bt.
  status = s().ImportMap(
      {message("uav1", before.map_bt.substr(0, before.map_bt.size() / 2))},
      &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  s().ExpectUnchanged("uav1", before, "truncated");

  status = s().ImportMap({message("uav1", "")}, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);

  status = s().ImportMap({message("", before.map_bt)}, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("vehicle_id"));

  status = s().ImportMap({}, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("vehicle_id"));

  status = s().ImportMap({message("uav1", before.map_bt.substr(0, 10)),
                          message("other", before.map_bt.substr(10))},
                         &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("vehicle_id"));

  std::vector<v1::ImportMapRequest> too_big = {message("uav1", before.map_bt)};
  too_big.push_back(message("", std::string(4096, 'x')));
  status = s().ImportMap(too_big, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(status.error_message(), HasSubstr("max_import_bytes"));
  s().ExpectUnchanged("uav1", before, "bad imports");

  // The same bytes are accepted whole.
  status = s().ImportMap({message("uav1", before.map_bt)}, &response);
  EXPECT_TRUE(status.ok()) << status.error_message();
}

}  // namespace
}  // namespace blindspot::server
