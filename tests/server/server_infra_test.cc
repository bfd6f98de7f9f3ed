// PlannerServer around the service: option checks, the vehicle defaults
// file, grpc.health.v1, server reflection, the listening port, message
// size limits and persistence across a restart.
#include <gmock/gmock.h>
#include <google/protobuf/descriptor.h>
#include <google/protobuf/dynamic_message.h>
#include <google/protobuf/message.h>
#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "tests/server/server_test_util.h"

namespace blindspot::server {
namespace {

using ::testing::HasSubstr;
using testing::PlanRequest;
using testing::TestServer;
using testing::Vec;
using testing::WallUpdate;
using testing::WallWorldConfig;
using Stub = v1::PlannerService::Stub;

const Eigen::Vector3d kStart(0, 0, 1);

std::string TempPath(const std::string& name) {
  const ::testing::TestInfo* info =
      ::testing::UnitTest::GetInstance()->current_test_info();
  std::filesystem::path dir =
      std::filesystem::path(::testing::TempDir()) /
      absl::StrCat("blindspot_server_test_", info->name(), "_", getpid());
  std::filesystem::create_directories(dir);
  return (dir / name).string();
}

TEST(ServerOptionsTest, ValidateNamesTheOption) {
  EXPECT_TRUE(ValidateServerOptions(ServerOptions{}).ok());
  struct Case {
    const char* field;
    void (*spoil)(ServerOptions*);
  };
  const Case cases[] = {
      {"listen_address", [](ServerOptions* o) { o->listen_address = ""; }},
      {"listen_address",
       [](ServerOptions* o) { o->listen_address = "localhost"; }},
      {"listen_address",
       [](ServerOptions* o) { o->listen_address = "127.0.0.1:70000"; }},
      {"workers", [](ServerOptions* o) { o->workers = -1; }},
      {"max_vehicles", [](ServerOptions* o) { o->max_vehicles = 0; }},
      {"max_message_bytes", [](ServerOptions* o) { o->max_message_bytes = 1; }},
      {"max_message_bytes",
       [](ServerOptions* o) { o->max_message_bytes = int64_t{1} << 40; }},
      {"max_points_per_frame",
       [](ServerOptions* o) { o->max_points_per_frame = 0; }},
      {"max_import_bytes", [](ServerOptions* o) { o->max_import_bytes = -1; }},
      {"save_interval_s",
       [](ServerOptions* o) {
         o->save_interval_s = std::numeric_limits<double>::quiet_NaN();
       }},
      {"save_interval_s", [](ServerOptions* o) { o->save_interval_s = 0; }},
      {"base_vehicle_defaults",
       [](ServerOptions* o) {
         o->base_vehicle_defaults.planner.max_speed_mps = -1;
       }},
  };
  for (const Case& c : cases) {
    ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    c.spoil(&options);
    absl::Status status = ValidateServerOptions(options);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(std::string(status.message()), HasSubstr(c.field));
    // BuildAndStart checks the same.
    EXPECT_EQ(PlannerServer::BuildAndStart(options).status().code(),
              absl::StatusCode::kInvalidArgument)
        << c.field;
  }
}

TEST(ServerOptionsTest, VehicleDefaultsFileOverridesThePapersValues) {
  const std::string path = TempPath("defaults.json");
  {
    std::ofstream out(path);
    out << R"({"limits": {"maxSpeedMps": 2.5}, "replan": {"historyLimit": 7}})";
  }
  ServerOptions options;
  options.vehicle_defaults_file = path;
  TestServer s(options);
  ASSERT_TRUE(s.ok());
  v1::CreateVehicleResponse created;
  ASSERT_TRUE(s.Create("uav1", v1::VehicleConfig(), &created).ok());
  EXPECT_EQ(created.vehicle().config().limits().max_speed_mps(), 2.5);
  EXPECT_EQ(created.vehicle().config().replan().history_limit(), 7);
  // A field the request sets wins over the file.
  v1::VehicleConfig own;
  own.mutable_limits()->set_max_speed_mps(4.0);
  ASSERT_TRUE(s.Create("uav2", own, &created).ok());
  EXPECT_EQ(created.vehicle().config().limits().max_speed_mps(), 4.0);
  EXPECT_EQ(created.vehicle().config().replan().history_limit(), 7);
}

TEST(ServerOptionsTest, BadVehicleDefaultsFileIsNamed) {
  const std::string missing = TempPath("missing.json");
  const std::string garbage = TempPath("garbage.json");
  const std::string unknown = TempPath("unknown.json");
  const std::string invalid = TempPath("invalid.json");
  std::ofstream(garbage) << "{ not json";
  std::ofstream(unknown) << R"({"limits": {"maxWarp": 9}})";
  std::ofstream(invalid) << R"({"limits": {"maxSpeedMps": -3}})";
  for (const std::string& path : {missing, garbage, unknown, invalid}) {
    ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    options.vehicle_defaults_file = path;
    absl::Status status = PlannerServer::BuildAndStart(options).status();
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << path;
    EXPECT_THAT(std::string(status.message()), HasSubstr(path));
  }
}

TEST(ServerTest, PortInUseIsUnavailable) {
  TestServer first;
  ASSERT_TRUE(first.ok());
  ServerOptions options;
  options.listen_address = first.server().address();
  absl::Status status = PlannerServer::BuildAndStart(options).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kUnavailable) << status;
  EXPECT_THAT(std::string(status.message()), HasSubstr("listen_address"));
}

TEST(ServerTest, AddressAndShutdownTwice) {
  ServerOptions options;
  options.listen_address = "127.0.0.1:0";
  auto server = PlannerServer::BuildAndStart(options);
  ASSERT_TRUE(server.ok()) << server.status();
  EXPECT_GT((*server)->port(), 0);
  EXPECT_EQ((*server)->address(),
            absl::StrCat("127.0.0.1:", (*server)->port()));
  EXPECT_TRUE((*server)->Shutdown(absl::Seconds(1)).ok());
  EXPECT_TRUE((*server)->Shutdown(absl::Seconds(1)).ok());
  (*server)->Wait();  // returns: shut down
}

TEST(ServerTest, HealthIsServing) {
  TestServer s;
  ASSERT_TRUE(s.ok());
  auto health = grpc::health::v1::Health::NewStub(s.channel());
  for (const std::string& service :
       {std::string(), std::string("blindspot.v1.PlannerService")}) {
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "", absl::Seconds(10));
    grpc::health::v1::HealthCheckRequest request;
    request.set_service(service);
    grpc::health::v1::HealthCheckResponse response;
    grpc::Status status = health->Check(&ctx, request, &response);
    ASSERT_TRUE(status.ok()) << service << ": " << status.error_message();
    EXPECT_EQ(response.status(), grpc::health::v1::HealthCheckResponse::SERVING)
        << service;
  }
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(10));
  grpc::health::v1::HealthCheckRequest request;
  request.set_service("no.such.Service");
  grpc::health::v1::HealthCheckResponse response;
  EXPECT_EQ(health->Check(&ctx, request, &response).error_code(),
            grpc::StatusCode::NOT_FOUND);
}

TEST(ServerTest, HealthTurnsNotServingAtShutdown) {
  ServerOptions options;
  options.listen_address = "127.0.0.1:0";
  auto server = PlannerServer::BuildAndStart(options);
  ASSERT_TRUE(server.ok()) << server.status();
  auto health = grpc::health::v1::Health::NewStub(grpc::CreateChannel(
      (*server)->address(), grpc::InsecureChannelCredentials()));
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(20));
  grpc::health::v1::HealthCheckRequest request;
  request.set_service("blindspot.v1.PlannerService");
  auto watch = health->Watch(&ctx, request);
  grpc::health::v1::HealthCheckResponse response;
  ASSERT_TRUE(watch->Read(&response));
  EXPECT_EQ(response.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  std::thread stopper(
      [&] { EXPECT_TRUE((*server)->Shutdown(absl::Seconds(1)).ok()); });
  bool not_serving = false;
  while (watch->Read(&response)) {
    not_serving |=
        response.status() == grpc::health::v1::HealthCheckResponse::NOT_SERVING;
  }
  watch->Finish().IgnoreError();
  stopper.join();
  EXPECT_TRUE(not_serving);
}

// grpc.reflection.v1alpha over the generic stub: the message types come
// from the generated pool, where libgrpc++_reflection registered them
// (generating them here again would clash with that library).
TEST(ServerTest, ReflectionListsThePlannerService) {
  TestServer s;
  ASSERT_TRUE(s.ok());
  const google::protobuf::DescriptorPool* pool =
      google::protobuf::DescriptorPool::generated_pool();
  const google::protobuf::Descriptor* request_type =
      pool->FindMessageTypeByName(
          "grpc.reflection.v1alpha.ServerReflectionRequest");
  const google::protobuf::Descriptor* response_type =
      pool->FindMessageTypeByName(
          "grpc.reflection.v1alpha.ServerReflectionResponse");
  ASSERT_NE(request_type, nullptr);
  ASSERT_NE(response_type, nullptr);
  google::protobuf::MessageFactory* factory =
      google::protobuf::MessageFactory::generated_factory();
  std::unique_ptr<google::protobuf::Message> request(
      factory->GetPrototype(request_type)->New());
  request->GetReflection()->SetString(
      request.get(), request_type->FindFieldByName("list_services"), "*");
  const std::string request_bytes = request->SerializeAsString();

  grpc::GenericStub generic(s.channel());
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(10));
  grpc::CompletionQueue cq;
  std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call =
      generic.PrepareCall(
          &ctx,
          "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
          &cq);
  auto next = [&cq](intptr_t expected) {
    void* tag = nullptr;
    bool ok = false;
    const auto deadline = absl::ToChronoTime(absl::Now() + absl::Seconds(10));
    if (cq.AsyncNext(&tag, &ok, deadline) != grpc::CompletionQueue::GOT_EVENT) {
      return false;
    }
    return ok && reinterpret_cast<intptr_t>(tag) == expected;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  ASSERT_TRUE(next(1));
  grpc::Slice slice(request_bytes);
  grpc::ByteBuffer send(&slice, 1);
  call->Write(send, reinterpret_cast<void*>(2));
  ASSERT_TRUE(next(2));
  call->WritesDone(reinterpret_cast<void*>(3));
  ASSERT_TRUE(next(3));
  grpc::ByteBuffer received;
  call->Read(&received, reinterpret_cast<void*>(4));
  ASSERT_TRUE(next(4));
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(5));
  ASSERT_TRUE(next(5));
  EXPECT_TRUE(status.ok()) << status.error_message();
  cq.Shutdown();
  void* tag;
  bool ok;
  while (cq.Next(&tag, &ok)) {
  }

  std::vector<grpc::Slice> slices;
  ASSERT_TRUE(received.Dump(&slices).ok());
  std::string response_bytes;
  for (const grpc::Slice& s : slices) {
    response_bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  std::unique_ptr<google::protobuf::Message> response(
      factory->GetPrototype(response_type)->New());
  ASSERT_TRUE(response->ParseFromString(response_bytes));
  const google::protobuf::Message& list = response->GetReflection()->GetMessage(
      *response, response_type->FindFieldByName("list_services_response"));
  const google::protobuf::FieldDescriptor* services =
      list.GetDescriptor()->FindFieldByName("service");
  std::vector<std::string> names;
  for (int i = 0; i < list.GetReflection()->FieldSize(list, services); ++i) {
    const google::protobuf::Message& service =
        list.GetReflection()->GetRepeatedMessage(list, services, i);
    names.push_back(service.GetReflection()->GetString(
        service, service.GetDescriptor()->FindFieldByName("name")));
  }
  EXPECT_THAT(names, ::testing::Contains("blindspot.v1.PlannerService"));
  EXPECT_THAT(names, ::testing::Contains("grpc.health.v1.Health"));
}

TEST(ServerTest, MessagesUpToTheLimitPassLargerOnesAreRefused) {
  ServerOptions options;
  options.max_message_bytes = 256 << 10;
  TestServer s(options);
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  auto cloud_of = [](int points) {
    v1::UpdateMapRequest r;
    r.set_vehicle_id("uav1");
    r.set_stamp_s(0);
    for (int i = 0; i < points; ++i) {
      r.mutable_point_cloud()->add_points_xyz_m(2.0f);
      r.mutable_point_cloud()->add_points_xyz_m(0.0001f * i);
      r.mutable_point_cloud()->add_points_xyz_m(1.0f);
    }
    *r.mutable_point_cloud()->mutable_sensor_origin_m() = Vec(0, 0, 1);
    return r;
  };
  v1::UpdateMapRequest small = cloud_of(10'000);  // ~120 kB
  ASSERT_LT(small.ByteSizeLong(), 256u << 10);
  EXPECT_TRUE(s.UpdateMap(small).ok());
  v1::UpdateMapRequest large = cloud_of(40'000);  // ~480 kB
  ASSERT_GT(large.ByteSizeLong(), 256u << 10);
  EXPECT_EQ(s.UpdateMap(large).error_code(),
            grpc::StatusCode::RESOURCE_EXHAUSTED);
}

TEST(ServerPersistenceTest, VehiclesComeBackAfterARestart) {
  const std::string dir = TempPath("data");
  std::filesystem::remove_all(dir);
  ServerOptions options;
  options.data_dir = dir;
  v1::Vehicle saved;
  std::string saved_map;
  {
    TestServer s(options);
    ASSERT_TRUE(s.ok());
    ASSERT_TRUE(s.Create("keep", WallWorldConfig()).ok());
    ASSERT_TRUE(s.UpdateMap(WallUpdate("keep", 3.0, kStart, 0.0)).ok());
    ASSERT_TRUE(s.Plan(PlanRequest("keep", kStart, 0.0, Vec(8, 0, 1))).ok());
    ASSERT_TRUE(s.Create("gone", WallWorldConfig()).ok());
    ASSERT_TRUE(s.Get("keep", &saved).ok());
    ASSERT_TRUE(s.ExportMap("keep", &saved_map).ok());
    s.Stop();  // saves every vehicle
  }
  {
    TestServer s(options);
    ASSERT_TRUE(s.ok());
    // Nothing loads at start (a shared data dir): vehicles load on their
    // first call.
    EXPECT_EQ(s.server().num_vehicles(), 0);
    v1::Vehicle restored;
    ASSERT_TRUE(s.Get("keep", &restored).ok());
    EXPECT_EQ(s.server().num_vehicles(), 1);
    EXPECT_TRUE(testing::SameMessage(restored.config(), saved.config()));
    EXPECT_TRUE(restored.status().has_trajectory());
    EXPECT_EQ(restored.status().trajectory_id(),
              saved.status().trajectory_id());
    EXPECT_EQ(restored.status().map_revision(), saved.status().map_revision());
    EXPECT_EQ(restored.status().counters().plans(), 1);
    std::string restored_map;
    ASSERT_TRUE(s.ExportMap("keep", &restored_map).ok());
    EXPECT_TRUE(restored_map == saved_map);
    // An existing stored vehicle counts as existing for CreateVehicle.
    v1::CreateVehicleResponse again;
    v1::CreateVehicleRequest create;
    create.set_vehicle_id("gone");
    *create.mutable_config() = WallWorldConfig();
    ASSERT_TRUE(s.Call(&Stub::CreateVehicle, create, &again).ok());
    EXPECT_FALSE(again.created());
    v1::DeleteVehicleRequest del;
    del.set_vehicle_id("gone");
    v1::DeleteVehicleResponse deleted;
    ASSERT_TRUE(s.Call(&Stub::DeleteVehicle, del, &deleted).ok());
    s.Stop();
  }
  TestServer s(options);
  ASSERT_TRUE(s.ok());
  v1::Vehicle vehicle;
  EXPECT_EQ(s.Get("gone", &vehicle).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_TRUE(s.Get("keep", &vehicle).ok());
  EXPECT_EQ(s.server().num_vehicles(), 1);
}

// Two servers on one data dir: a vehicle is held by one at a time; the
// other answers UNAVAILABLE naming the holder, and takes it over when the
// holder gives it up (idle release) with every acknowledged map update.
TEST(ServerPersistenceTest, ReplicasShareADataDirWithLeases) {
  const std::string dir = TempPath("shared");
  std::filesystem::remove_all(dir);
  ServerOptions a_options;
  a_options.data_dir = dir;
  a_options.replica_id = "replica-a";
  a_options.save_interval_s = 0.05;  // also the idle-release check
  a_options.vehicle_idle_release_s = 0.3;
  ServerOptions b_options;
  b_options.data_dir = dir;
  b_options.replica_id = "replica-b";
  TestServer a(a_options);
  TestServer b(b_options);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE(a.Create("uav", WallWorldConfig()).ok());
  v1::UpdateMapResponse update;
  ASSERT_TRUE(a.UpdateMap(WallUpdate("uav", 3.0, kStart, 0.0), &update).ok());
  ASSERT_TRUE(a.UpdateMap(WallUpdate("uav", 3.2, kStart, 0.1), &update).ok());
  std::string map_a;
  ASSERT_TRUE(a.ExportMap("uav", &map_a).ok());
  // b: held by a (also for CreateVehicle).
  v1::Vehicle vehicle;
  grpc::Status held = b.Get("uav", &vehicle);
  EXPECT_EQ(held.error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_THAT(held.error_message(), ::testing::HasSubstr("'replica-a'"));
  EXPECT_EQ(b.Create("uav", WallWorldConfig()).error_code(),
            grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(b.Get("nobody", &vehicle).error_code(),
            grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(b.server().num_vehicles(), 0);
  // a gives it up when idle (bounded wait), b loads it.
  const absl::Time give_up = absl::Now() + absl::Seconds(20);
  while (a.server().num_vehicles() > 0 && absl::Now() < give_up) {
    absl::SleepFor(absl::Milliseconds(20));
  }
  ASSERT_EQ(a.server().num_vehicles(), 0);
  ASSERT_TRUE(b.Get("uav", &vehicle).ok());
  EXPECT_EQ(vehicle.status().map_revision(), update.update().map_revision());
  std::string map_b;
  ASSERT_TRUE(b.ExportMap("uav", &map_b).ok());
  EXPECT_TRUE(map_a == map_b);
  // Now a cannot have it back while b holds it.
  EXPECT_EQ(a.Get("uav", &vehicle).error_code(), grpc::StatusCode::UNAVAILABLE);
  b.Stop();  // saves and releases
  EXPECT_TRUE(a.Get("uav", &vehicle).ok());
}

TEST(ServerPersistenceTest, TheSaverWritesChangedVehicles) {
  const std::string dir = TempPath("data");
  std::filesystem::remove_all(dir);
  ServerOptions options;
  options.data_dir = dir;
  options.save_interval_s = 0.05;
  TestServer s(options);
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  const std::filesystem::path state =
      std::filesystem::path(dir) / "vehicles" / "uav1" / "state.pb";
  // Bounded wait for the background saver (no timing asserted).
  const absl::Time give_up = absl::Now() + absl::Seconds(20);
  while (!std::filesystem::exists(state) && absl::Now() < give_up) {
    absl::SleepFor(absl::Milliseconds(20));
  }
  EXPECT_TRUE(std::filesystem::exists(state));
}

}  // namespace
}  // namespace blindspot::server
