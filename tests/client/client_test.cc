// Tests of blindspot::Client (client/client.h) against the real server
// (server/server.h) in-process on 127.0.0.1: every typed call, the routing
// header, deadlines, and which calls are retried on UNAVAILABLE.
#include "client/client.h"

#include <arpa/inet.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/support/client_interceptor.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/server.h"

namespace blindspot {
namespace {

using ::testing::HasSubstr;
using ::testing::StartsWith;

constexpr char kHeader[] = "x-blindspot-vehicle";
constexpr char kBtMagic[] = "# Octomap OcTree binary file";

// ----------------------------------------------------------------- helpers

std::unique_ptr<server::PlannerServer> StartServer(const std::string& listen,
                                                   bool require_header) {
  server::ServerOptions options;
  options.listen_address = listen;
  options.workers = 2;
  options.require_routing_header = require_header;
  absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
      server::PlannerServer::BuildAndStart(options);
  EXPECT_TRUE(s.ok()) << s.status();
  return s.ok() ? std::move(*s) : nullptr;
}

// A port on 127.0.0.1 nothing listens on (bound, read, closed).
int UnusedPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  EXPECT_GE(fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  EXPECT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
  socklen_t len = sizeof(addr);
  EXPECT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);
  ::close(fd);
  return ntohs(addr.sin_port);
}

// Every attempt the client makes: the method and the routing header sent.
class CallLog {
 public:
  struct Entry {
    std::string method;
    std::optional<std::string> vehicle_header;
  };
  void Add(Entry entry) {
    absl::MutexLock lock(&mu_);
    entries_.push_back(std::move(entry));
  }
  std::vector<Entry> Entries() const {
    absl::MutexLock lock(&mu_);
    return entries_;
  }
  // Attempts of the method whose full name ends with "/<name>".
  int Count(const std::string& name) const {
    int n = 0;
    for (const Entry& e : Entries()) {
      if (absl::EndsWith(e.method, "/" + name)) ++n;
    }
    return n;
  }

 private:
  mutable absl::Mutex mu_;
  std::vector<Entry> entries_ ABSL_GUARDED_BY(mu_);
};

class LoggingInterceptor : public grpc::experimental::Interceptor {
 public:
  LoggingInterceptor(CallLog* log, std::string method)
      : log_(log), method_(std::move(method)) {}
  void Intercept(
      grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(
            grpc::experimental::InterceptionHookPoints::
                PRE_SEND_INITIAL_METADATA)) {
      std::multimap<std::string, std::string>* metadata =
          methods->GetSendInitialMetadata();
      CallLog::Entry entry{method_, std::nullopt};
      if (auto it = metadata->find(kHeader); it != metadata->end()) {
        entry.vehicle_header = it->second;
      }
      log_->Add(std::move(entry));
    }
    methods->Proceed();
  }

 private:
  CallLog* log_;
  std::string method_;
};

class LoggingFactory
    : public grpc::experimental::ClientInterceptorFactoryInterface {
 public:
  explicit LoggingFactory(CallLog* log) : log_(log) {}
  grpc::experimental::Interceptor* CreateClientInterceptor(
      grpc::experimental::ClientRpcInfo* info) override {
    return new LoggingInterceptor(log_, info->method());
  }

 private:
  CallLog* log_;
};

// A client whose channel records every attempt in `log`.
std::unique_ptr<Client> LoggingClient(const ClientOptions& options,
                                      CallLog* log) {
  std::vector<
      std::unique_ptr<grpc::experimental::ClientInterceptorFactoryInterface>>
      factories;
  factories.push_back(std::make_unique<LoggingFactory>(log));
  std::shared_ptr<grpc::Channel> channel =
      grpc::experimental::CreateCustomChannelWithInterceptors(
          options.target, grpc::InsecureChannelCredentials(),
          grpc::ChannelArguments(), std::move(factories));
  return std::make_unique<Client>(channel, options);
}

v1::Vec3 Vec(double x, double y, double z) {
  v1::Vec3 v;
  v.set_x(x);
  v.set_y(y);
  v.set_z(z);
  return v;
}

// A 2 m x 2 m wall at x = 3 seen from (0, 0, 1): 41 x 41 points.
constexpr int kWallPoints = 41 * 41;
v1::UpdateMapRequest WallUpdate(const std::string& id, double stamp_s) {
  v1::UpdateMapRequest request;
  request.set_vehicle_id(id);
  request.set_stamp_s(stamp_s);
  v1::PointCloud* cloud = request.mutable_point_cloud();
  for (int i = 0; i <= 40; ++i) {
    for (int k = 0; k <= 40; ++k) {
      cloud->add_points_xyz_m(3.0f);
      cloud->add_points_xyz_m(-1.0f + 0.05f * i);
      cloud->add_points_xyz_m(0.05f * k);
    }
  }
  *cloud->mutable_sensor_origin_m() = Vec(0, 0, 1);
  return request;
}

v1::VehicleState AtRest(double x, double y, double z, double stamp_s) {
  v1::VehicleState state;
  *state.mutable_position_m() = Vec(x, y, z);
  *state.mutable_velocity_mps() = Vec(0, 0, 0);
  *state.mutable_acceleration_mps2() = Vec(0, 0, 0);
  state.set_stamp_s(stamp_s);
  return state;
}

v1::CreateVehicleRequest Create(const std::string& id) {
  v1::CreateVehicleRequest request;
  request.set_vehicle_id(id);
  return request;
}

// ------------------------------------------------------------ the fixture

// A server that requires the routing header, and a client that logs what
// it sends.
class ClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    server_ = StartServer("127.0.0.1:0", /*require_header=*/true);
    ASSERT_NE(server_, nullptr);
    options_.target = server_->address();
    client_ = LoggingClient(options_, &log_);
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Shutdown(absl::Seconds(1)).IgnoreError();
  }

  std::unique_ptr<server::PlannerServer> server_;
  ClientOptions options_;
  CallLog log_;
  std::unique_ptr<Client> client_;
};

// ------------------------------------------------------------------ tests

TEST(ClientConnectTest, RejectsOptionsNamingTheField) {
  struct Case {
    void (*mutate)(ClientOptions*);
    const char* field;
  };
  const Case cases[] = {
      {[](ClientOptions* o) { o->target = ""; }, "target"},
      {[](ClientOptions* o) { o->default_deadline = absl::ZeroDuration(); },
       "default_deadline"},
      {[](ClientOptions* o) { o->max_attempts = 0; }, "max_attempts"},
      {[](ClientOptions* o) { o->initial_backoff = absl::Seconds(-1); },
       "initial_backoff"},
      {[](ClientOptions* o) { o->max_backoff = absl::Milliseconds(1); },
       "max_backoff"},
      {[](ClientOptions* o) { o->max_message_bytes = 100; },
       "max_message_bytes"},
  };
  for (const Case& c : cases) {
    ClientOptions options;
    c.mutate(&options);
    absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
    EXPECT_EQ(client.status().code(), absl::StatusCode::kInvalidArgument)
        << c.field;
    EXPECT_THAT(std::string(client.status().message()), StartsWith(c.field));
  }
  EXPECT_TRUE(Client::Connect(ClientOptions()).ok());
}

TEST_F(ClientTest, VehicleLifecycle) {
  absl::StatusOr<v1::CreateVehicleResponse> created =
      client_->CreateVehicle(Create("uav-b"));
  ASSERT_TRUE(created.ok()) << created.status();
  EXPECT_TRUE(created->created());
  EXPECT_EQ(created->vehicle().vehicle_id(), "uav-b");
  EXPECT_EQ(created->vehicle().config().mode(), v1::PLANNER_MODE_FRAMEWORK);

  absl::StatusOr<v1::CreateVehicleResponse> again =
      client_->CreateVehicle(Create("uav-b"));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_FALSE(again->created());

  v1::CreateVehicleRequest other = Create("uav-b");
  other.mutable_config()->set_mode(v1::PLANNER_MODE_OPTIMISTIC);
  EXPECT_EQ(client_->CreateVehicle(other).status().code(),
            absl::StatusCode::kAlreadyExists);
  ASSERT_TRUE(client_->CreateVehicle(Create("uav-a")).ok());

  v1::UpdateVehicleConfigRequest update;
  update.set_vehicle_id("uav-b");
  update.mutable_config()->mutable_limits()->set_max_speed_mps(2.5);
  absl::StatusOr<v1::Vehicle> updated = client_->UpdateVehicleConfig(update);
  ASSERT_TRUE(updated.ok()) << updated.status();
  EXPECT_EQ(updated->config().limits().max_speed_mps(), 2.5);

  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav-b");
  absl::StatusOr<v1::Vehicle> vehicle = client_->GetVehicle(get);
  ASSERT_TRUE(vehicle.ok()) << vehicle.status();
  EXPECT_EQ(vehicle->vehicle_id(), "uav-b");
  EXPECT_EQ(vehicle->config().limits().max_speed_mps(), 2.5);
  EXPECT_FALSE(vehicle->status().has_trajectory());

  v1::UpdateVehicleConfigRequest map_change;
  map_change.set_vehicle_id("uav-b");
  map_change.mutable_config()->mutable_map()->set_resolution_m(0.2);
  EXPECT_EQ(client_->UpdateVehicleConfig(map_change).status().code(),
            absl::StatusCode::kFailedPrecondition);

  absl::StatusOr<v1::ListVehiclesResponse> list = client_->ListVehicles();
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->vehicles_size(), 2);
  EXPECT_EQ(list->vehicles(0).vehicle_id(), "uav-a");
  EXPECT_EQ(list->vehicles(1).vehicle_id(), "uav-b");

  EXPECT_TRUE(client_->DeleteVehicle("uav-b").ok());
  EXPECT_EQ(client_->GetVehicle(get).status().code(),
            absl::StatusCode::kNotFound);
  // A first attempt's NOT_FOUND is an answer, not a lost retry.
  absl::Status deleted_again = client_->DeleteVehicle("uav-b");
  EXPECT_EQ(deleted_again.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(deleted_again.message(), HasSubstr("uav-b"));
  EXPECT_EQ(log_.Count("DeleteVehicle"), 2);
}

TEST_F(ClientTest, PlanningCalls) {
  ASSERT_TRUE(client_->CreateVehicle(Create("uav1")).ok());

  absl::StatusOr<v1::UpdateMapResponse> map =
      client_->UpdateMap(WallUpdate("uav1", 0.0));
  ASSERT_TRUE(map.ok()) << map.status();
  EXPECT_EQ(map->update().stats().points_in(), kWallPoints);
  EXPECT_GT(map->update().stats().occupied_updates(), 0);
  EXPECT_GE(map->update().map_revision(), 1u);

  v1::PlanInitialRequest plan;
  plan.set_vehicle_id("uav1");
  *plan.mutable_state() = AtRest(0, 0, 1, 0.1);
  *plan.mutable_goal_m() = Vec(2, 0, 1);
  plan.set_sample_interval_s(0.25);
  absl::StatusOr<v1::PlanInitialResponse> planned = client_->PlanInitial(plan);
  ASSERT_TRUE(planned.ok()) << planned.status();
  const v1::Trajectory& trajectory = planned->trajectory();
  EXPECT_NE(trajectory.trajectory_id(), 0u);
  EXPECT_EQ(trajectory.start_stamp_s(), 0.1);
  EXPECT_GT(trajectory.duration_s(), 0.0);
  EXPECT_GE(trajectory.segments_size(), 1);
  ASSERT_GE(trajectory.samples_size(), 2);
  EXPECT_EQ(trajectory.samples(0).t_s(), 0.0);
  EXPECT_EQ(trajectory.samples(1).t_s(), 0.25);
  const v1::TrajectorySample& last =
      trajectory.samples(trajectory.samples_size() - 1);
  EXPECT_EQ(last.t_s(), trajectory.duration_s());
  EXPECT_TRUE(planned->plan().reached_final_goal());
  EXPECT_NEAR(last.position_m().x(), 2.0, 0.1);

  v1::ClassifyOcclusionRequest classify;
  classify.set_vehicle_id("uav1");
  *classify.mutable_state() = AtRest(0, 0, 1, 0.2);
  absl::StatusOr<v1::ClassifyOcclusionResponse> classified =
      client_->ClassifyOcclusion(classify);
  ASSERT_TRUE(classified.ok()) << classified.status();
  EXPECT_NE(classified->occlusion().occlusion_class(),
            v1::OCCLUSION_CLASS_UNSPECIFIED);
  EXPECT_EQ(classified->trajectory_start_stamp_s(), 0.1);

  v1::GetBestCandidateRequest best;
  best.set_vehicle_id("uav1");
  *best.mutable_state() = AtRest(0, 0, 1, 0.2);
  absl::StatusOr<v1::GetBestCandidateResponse> decided =
      client_->GetBestCandidate(best);
  ASSERT_TRUE(decided.ok()) << decided.status();
  EXPECT_NE(decided->decision().kind(), v1::SWITCH_KIND_UNSPECIFIED);
  EXPECT_GE(decided->trajectory().segments_size(), 1);

  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = AtRest(0, 0, 1, 0.3);
  absl::StatusOr<v1::StepResponse> stepped = client_->Step(step);
  ASSERT_TRUE(stepped.ok()) << stepped.status();
  EXPECT_NE(stepped->trajectory().trajectory_id(), 0u);
  EXPECT_GE(stepped->counters().plans(), 1);

  // A stamp going backwards is the server's FAILED_PRECONDITION, message
  // and all.
  *step.mutable_state() = AtRest(0, 0, 1, 0.0);
  absl::StatusOr<v1::StepResponse> backwards = client_->Step(step);
  EXPECT_EQ(backwards.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(backwards.status().message(), HasSubstr("stamp"));

  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav1");
  absl::StatusOr<v1::Vehicle> vehicle = client_->GetVehicle(get);
  ASSERT_TRUE(vehicle.ok()) << vehicle.status();
  EXPECT_TRUE(vehicle->status().has_trajectory());
  EXPECT_EQ(vehicle->status().map_revision(), map->update().map_revision());
}

TEST_F(ClientTest, ExportAndImportMapRoundTrip) {
  ASSERT_TRUE(client_->CreateVehicle(Create("src")).ok());
  ASSERT_TRUE(client_->CreateVehicle(Create("dst")).ok());
  ASSERT_TRUE(client_->UpdateMap(WallUpdate("src", 0.0)).ok());

  absl::StatusOr<std::string> bt = client_->ExportMap("src");
  ASSERT_TRUE(bt.ok()) << bt.status();
  EXPECT_THAT(*bt, StartsWith(kBtMagic));

  // Small chunks: the server sees many messages and must get them whole.
  absl::StatusOr<v1::ImportMapResponse> imported =
      client_->ImportMap("dst", *bt, {}, /*chunk_bytes=*/100);
  ASSERT_TRUE(imported.ok()) << imported.status();
  EXPECT_EQ(imported->bytes_received(), bt->size());
  EXPECT_GT(imported->occupied_cells(), 0u);
  EXPECT_GE(imported->map_revision(), 1u);

  absl::StatusOr<std::string> back = client_->ExportMap("dst");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, *bt);

  EXPECT_EQ(client_->ExportMap("nobody").status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->ImportMap("dst", "not a bt file").status().code(),
            absl::StatusCode::kInvalidArgument);
  const int attempts = static_cast<int>(log_.Entries().size());
  EXPECT_EQ(client_->ImportMap("dst", *bt, {}, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(static_cast<int>(log_.Entries().size()), attempts);  // not sent
}

TEST_F(ClientTest, EveryVehicleCallSendsTheRoutingHeader) {
  ASSERT_TRUE(client_->CreateVehicle(Create("uav7")).ok());
  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav7");
  ASSERT_TRUE(client_->GetVehicle(get).ok());
  ASSERT_TRUE(client_->UpdateMap(WallUpdate("uav7", 0.0)).ok());
  absl::StatusOr<std::string> bt = client_->ExportMap("uav7");
  ASSERT_TRUE(bt.ok()) << bt.status();
  ASSERT_TRUE(client_->ImportMap("uav7", *bt).ok());
  ASSERT_TRUE(client_->ListVehicles().ok());
  ASSERT_TRUE(client_->DeleteVehicle("uav7").ok());

  // The server requires the header, so the calls above passing means it
  // accepted it; the log shows what was sent.
  std::map<std::string, std::optional<std::string>> sent;
  for (const CallLog::Entry& e : log_.Entries()) {
    sent[e.method.substr(e.method.rfind('/') + 1)] = e.vehicle_header;
  }
  for (const char* method : {"CreateVehicle", "GetVehicle", "UpdateMap",
                             "ExportMap", "ImportMap", "DeleteVehicle"}) {
    ASSERT_EQ(sent.count(method), 1u) << method;
    EXPECT_EQ(sent[method], std::optional<std::string>("uav7")) << method;
  }
  EXPECT_EQ(sent["ListVehicles"], std::nullopt);
}

TEST_F(ClientTest, RawCallsWithAWrongOrNoHeaderFail) {
  ASSERT_TRUE(client_->CreateVehicle(Create("uav1")).ok());
  std::unique_ptr<v1::PlannerService::Stub> stub =
      v1::PlannerService::NewStub(grpc::CreateChannel(
          server_->address(), grpc::InsecureChannelCredentials()));
  v1::GetVehicleRequest request;
  request.set_vehicle_id("uav1");
  v1::Vehicle response;
  {
    grpc::ClientContext context;
    context.AddMetadata(kHeader, "uav2");
    grpc::Status status = stub->GetVehicle(&context, request, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  }
  {
    grpc::ClientContext context;  // no header: this server requires it
    grpc::Status status = stub->GetVehicle(&context, request, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  }
  {
    grpc::ClientContext context;
    context.AddMetadata(kHeader, "uav1");
    grpc::Status status = stub->GetVehicle(&context, request, &response);
    EXPECT_TRUE(status.ok()) << status.error_message();
    EXPECT_EQ(response.vehicle_id(), "uav1");
  }
}

TEST_F(ClientTest, IdsThatCannotBeAHeaderAreRefusedUnsent) {
  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav\n1");
  absl::StatusOr<v1::Vehicle> vehicle = client_->GetVehicle(get);
  EXPECT_EQ(vehicle.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(vehicle.status().message()),
              StartsWith("vehicle_id"));
  EXPECT_TRUE(log_.Entries().empty());
}

TEST_F(ClientTest, DeadlinesAreValidatedAndOverrideTheDefault) {
  const CallOptions negative{absl::Seconds(-1)};
  absl::Status s = client_->HealthCheck("", negative);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("deadline"));
  EXPECT_EQ(client_->ListVehicles({absl::ZeroDuration()}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(log_.Entries().empty());  // nothing was sent

  // A generous per-call deadline overrides a hopeless default one.
  ClientOptions options = options_;
  options.default_deadline = absl::Nanoseconds(1);
  std::unique_ptr<Client> hasty = LoggingClient(options, &log_);
  EXPECT_TRUE(hasty->ListVehicles({absl::Seconds(10)}).ok());
}

// A listening socket that never accepts nor answers: calls to it can only
// end by their deadline.
class BlackHole {
 public:
  BlackHole() {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    EXPECT_EQ(::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
    EXPECT_EQ(::listen(fd_, 16), 0);
    socklen_t len = sizeof(addr);
    EXPECT_EQ(::getsockname(fd_, reinterpret_cast<sockaddr*>(&addr), &len), 0);
    port_ = ntohs(addr.sin_port);
  }
  ~BlackHole() { ::close(fd_); }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }

 private:
  int fd_ = -1;
  int port_ = 0;
};

TEST(ClientDeadlineTest, CallsEndAtTheirDeadline) {
  BlackHole hole;
  ClientOptions options;
  options.target = hole.address();
  options.default_deadline = absl::Milliseconds(100);
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(options, &log);

  // The default deadline.
  EXPECT_EQ(client->ListVehicles().status().code(),
            absl::StatusCode::kDeadlineExceeded);
  // A per-call one, on unary, server-streaming and client-streaming calls.
  const CallOptions tiny{absl::Milliseconds(50)};
  v1::PlanInitialRequest plan;
  plan.set_vehicle_id("uav1");
  *plan.mutable_state() = AtRest(0, 0, 1, 0.0);
  *plan.mutable_goal_m() = Vec(2, 0, 1);
  EXPECT_EQ(client->PlanInitial(plan, tiny).status().code(),
            absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(client->ExportMap("uav1", tiny).status().code(),
            absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(client->ImportMap("uav1", "bytes", tiny).status().code(),
            absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(client->HealthCheck("", tiny).code(),
            absl::StatusCode::kDeadlineExceeded);
  // DEADLINE_EXCEEDED is not retried, even for idempotent calls.
  EXPECT_EQ(log.Count("ListVehicles"), 1);
  EXPECT_EQ(log.Count("ExportMap"), 1);
  EXPECT_EQ(log.Count("Check"), 1);
}

TEST_F(ClientTest, HealthCheck) {
  EXPECT_TRUE(client_->HealthCheck().ok());
  EXPECT_TRUE(client_->HealthCheck("blindspot.v1.PlannerService").ok());
  EXPECT_EQ(client_->HealthCheck("no.such.Service").code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(log_.Count("Check"), 3);
}

// ------------------------------------------------------------------ retries

// Options for a client pointed at a port where nothing listens yet.
ClientOptions RetryOptions(int port) {
  ClientOptions options;
  options.target = "127.0.0.1:" + std::to_string(port);
  options.max_attempts = 10;
  options.initial_backoff = absl::Milliseconds(50);
  options.max_backoff = absl::Milliseconds(500);
  options.default_deadline = absl::Seconds(20);
  return options;
}

// Starts a server on `port` after `delay` in its own thread.
class DelayedServer {
 public:
  DelayedServer(int port, absl::Duration delay)
      : thread_([this, port, delay] {
          absl::SleepFor(delay);
          server_ = StartServer("127.0.0.1:" + std::to_string(port), false);
        }) {}
  ~DelayedServer() {
    thread_.join();
    if (server_ != nullptr) server_->Shutdown(absl::Seconds(1)).IgnoreError();
  }

 private:
  std::unique_ptr<server::PlannerServer> server_;
  std::thread thread_;
};

TEST(ClientRetryTest, IdempotentCallSucceedsOnceTheServerComesUp) {
  const int port = UnusedPort();
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(RetryOptions(port), &log);

  // Nothing listens: calls that change state fail after one attempt.
  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = AtRest(0, 0, 1, 0.0);
  EXPECT_EQ(client->Step(step).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(client->UpdateMap(WallUpdate("uav1", 0.0)).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(client->ImportMap("uav1", "bytes").status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(log.Count("Step"), 1);
  EXPECT_EQ(log.Count("UpdateMap"), 1);
  EXPECT_EQ(log.Count("ImportMap"), 1);

  DelayedServer server(port, absl::Milliseconds(100));
  absl::StatusOr<v1::CreateVehicleResponse> created =
      client->CreateVehicle(Create("uav1"));
  ASSERT_TRUE(created.ok()) << created.status();
  EXPECT_TRUE(created->created());
  EXPECT_GE(log.Count("CreateVehicle"), 2);

  // Now the server is there, the same Step reaches it.
  EXPECT_TRUE(client->Step(step).status().code() !=
              absl::StatusCode::kUnavailable);
  EXPECT_EQ(log.Count("Step"), 2);
}

TEST(ClientRetryTest, StepIsNotRetriedWhileAServerComesUp) {
  const int port = UnusedPort();
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(RetryOptions(port), &log);
  DelayedServer server(port, absl::Milliseconds(100));
  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = AtRest(0, 0, 1, 0.0);
  EXPECT_EQ(client->Step(step).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(log.Count("Step"), 1);
  // An idempotent call issued after it is retried until the server answers.
  EXPECT_TRUE(client->ListVehicles().ok());
  EXPECT_GE(log.Count("ListVehicles"), 2);
}

TEST(ClientRetryTest, DeleteNotFoundAfterUnavailableCountsAsDeleted) {
  const int port = UnusedPort();
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(RetryOptions(port), &log);
  DelayedServer server(port, absl::Milliseconds(100));
  EXPECT_TRUE(client->DeleteVehicle("ghost").ok());
  EXPECT_GE(log.Count("DeleteVehicle"), 2);
  // With the server up, the first attempt's NOT_FOUND stands.
  EXPECT_EQ(client->DeleteVehicle("ghost").code(), absl::StatusCode::kNotFound);
}

TEST(ClientRetryTest, GivesUpAfterMaxAttempts) {
  ClientOptions options = RetryOptions(UnusedPort());
  options.max_attempts = 3;
  options.initial_backoff = absl::Milliseconds(1);
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(options, &log);
  v1::GetVehicleRequest get;
  get.set_vehicle_id("uav1");
  EXPECT_EQ(client->GetVehicle(get).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(log.Count("GetVehicle"), 3);
  EXPECT_EQ(client->HealthCheck().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(log.Count("Check"), 3);
}

TEST(ClientRetryTest, StopsRetryingAtTheDeadline) {
  ClientOptions options = RetryOptions(UnusedPort());
  options.max_attempts = 1000;
  options.initial_backoff = absl::Milliseconds(20);
  CallLog log;
  std::unique_ptr<Client> client = LoggingClient(options, &log);
  EXPECT_EQ(client->ListVehicles({absl::Milliseconds(200)}).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_GE(log.Count("ListVehicles"), 1);
  EXPECT_LT(log.Count("ListVehicles"), 1000);
}

}  // namespace
}  // namespace blindspot
