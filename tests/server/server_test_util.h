// Helpers for the service tests: an in-process PlannerServer on
// 127.0.0.1:0 with a stub, a small wall world fed as real point clouds, and
// a snapshot of a vehicle (GetVehicle with its history + ExportMap bytes) to
// check that a failed call changed nothing.
//
// The wall world (as tests/session/wall_world.h, but built from sensor
// data): a wall across x at x_m, y in [-3, 3] m, z in [0.2, 2.5] m, the
// vehicle at (0, 0, 1), the goal (8, 0, 1) behind the wall, bounds
// (-2, -8, 0) - (12, 8, 3).
#ifndef BLINDSPOT_TESTS_SERVER_SERVER_TEST_UTIL_H_
#define BLINDSPOT_TESTS_SERVER_SERVER_TEST_UTIL_H_

#include <google/protobuf/util/message_differencer.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "blindspot/v1/planner.grpc.pb.h"
#include "server/planner_service.h"
#include "server/server.h"

namespace blindspot::server::testing {

inline v1::Vec3 Vec(double x, double y, double z) {
  v1::Vec3 v;
  v.set_x(x);
  v.set_y(y);
  v.set_z(z);
  return v;
}

inline v1::VehicleState State(const Eigen::Vector3d& p, double stamp_s) {
  v1::VehicleState s;
  *s.mutable_position_m() = Vec(p.x(), p.y(), p.z());
  *s.mutable_velocity_mps() = Vec(0, 0, 0);
  *s.mutable_acceleration_mps2() = Vec(0, 0, 0);
  s.set_stamp_s(stamp_s);
  return s;
}

// The state at a trajectory sample, stamped start + t.
inline v1::VehicleState StateAt(const v1::Trajectory& trajectory,
                                const v1::TrajectorySample& sample) {
  v1::VehicleState s;
  *s.mutable_position_m() = sample.position_m();
  *s.mutable_velocity_mps() = sample.velocity_mps();
  *s.mutable_acceleration_mps2() = sample.acceleration_mps2();
  s.set_stamp_s(trajectory.start_stamp_s() + sample.t_s());
  return s;
}

inline v1::VehicleConfig WallWorldConfig() {
  v1::VehicleConfig c;
  c.set_mode(v1::PLANNER_MODE_FRAMEWORK);
  *c.mutable_map()->mutable_bounds_m()->mutable_min_m() = Vec(-2, -8, 0);
  *c.mutable_map()->mutable_bounds_m()->mutable_max_m() = Vec(12, 8, 3);
  return c;
}

// The face of the wall at x_m as the sensor at `origin` sees it.
inline v1::PointCloud WallCloud(double x_m, const Eigen::Vector3d& origin,
                                double step_m = 0.1) {
  v1::PointCloud cloud;
  for (double y = -3.0; y <= 3.0 + 1e-9; y += step_m) {
    for (double z = 0.2; z <= 2.5 + 1e-9; z += step_m) {
      cloud.add_points_xyz_m(static_cast<float>(x_m + 0.01));
      cloud.add_points_xyz_m(static_cast<float>(y));
      cloud.add_points_xyz_m(static_cast<float>(z));
    }
  }
  *cloud.mutable_sensor_origin_m() = Vec(origin.x(), origin.y(), origin.z());
  return cloud;
}

inline v1::UpdateMapRequest WallUpdate(const std::string& id, double x_m,
                                       const Eigen::Vector3d& origin,
                                       double stamp_s) {
  v1::UpdateMapRequest r;
  r.set_vehicle_id(id);
  r.set_stamp_s(stamp_s);
  *r.mutable_point_cloud() = WallCloud(x_m, origin);
  return r;
}

inline v1::PlanInitialRequest PlanRequest(const std::string& id,
                                          const Eigen::Vector3d& from,
                                          double stamp_s, const v1::Vec3& goal,
                                          double sample_interval_s = 0.1) {
  v1::PlanInitialRequest r;
  r.set_vehicle_id(id);
  *r.mutable_state() = State(from, stamp_s);
  *r.mutable_goal_m() = goal;
  r.set_sample_interval_s(sample_interval_s);
  return r;
}

// A call's context: a deadline (bounded tests) and, unless `header` is
// empty, the routing header.
inline void Prepare(grpc::ClientContext* ctx, const std::string& header,
                    absl::Duration deadline = absl::Seconds(60)) {
  ctx->set_deadline(absl::ToChronoTime(absl::Now() + deadline));
  if (!header.empty()) ctx->AddMetadata(kRoutingHeader, header);
}

// What a failed call must leave alone.
struct VehicleSnapshot {
  v1::Vehicle vehicle;  // with up to 1000 decisions of history
  std::string map_bt;   // ExportMap bytes
};

inline bool SameMessage(const google::protobuf::Message& a,
                        const google::protobuf::Message& b) {
  return google::protobuf::util::MessageDifferencer::Equals(a, b);
}

class TestServer {
 public:
  explicit TestServer(ServerOptions options = {}) {
    options.listen_address = "127.0.0.1:0";
    if (options.workers == 0) options.workers = 2;
    auto server = PlannerServer::BuildAndStart(options);
    EXPECT_TRUE(server.ok()) << server.status();
    if (!server.ok()) return;
    server_ = *std::move(server);
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(-1);
    args.SetMaxSendMessageSize(-1);
    channel_ = grpc::CreateCustomChannel(
        server_->address(), grpc::InsecureChannelCredentials(), args);
    stub_ = v1::PlannerService::NewStub(channel_);
  }

  bool ok() const { return server_ != nullptr; }
  PlannerServer& server() { return *server_; }
  v1::PlannerService::Stub& stub() { return *stub_; }
  std::shared_ptr<grpc::Channel> channel() { return channel_; }
  void Stop() {
    if (server_) {
      EXPECT_TRUE(server_->Shutdown(absl::Seconds(5)).ok());
    }
    server_.reset();
  }

  // Unary call with the routing header set to `header` (empty: none).
  template <typename Request, typename Response>
  grpc::Status Call(grpc::Status (v1::PlannerService::Stub::*method)(
                        grpc::ClientContext*, const Request&, Response*),
                    const Request& request, Response* response,
                    const std::string& header = "") {
    grpc::ClientContext ctx;
    Prepare(&ctx, header);
    return (stub_.get()->*method)(&ctx, request, response);
  }

  grpc::Status Create(const std::string& id, const v1::VehicleConfig& config,
                      v1::CreateVehicleResponse* out = nullptr) {
    v1::CreateVehicleRequest request;
    request.set_vehicle_id(id);
    *request.mutable_config() = config;
    v1::CreateVehicleResponse response;
    grpc::Status s = Call(&v1::PlannerService::Stub::CreateVehicle, request,
                          out ? out : &response);
    return s;
  }

  grpc::Status Get(const std::string& id, v1::Vehicle* out,
                   int history_limit = 0) {
    v1::GetVehicleRequest request;
    request.set_vehicle_id(id);
    request.set_history_limit(history_limit);
    return Call(&v1::PlannerService::Stub::GetVehicle, request, out);
  }

  grpc::Status UpdateMap(const v1::UpdateMapRequest& request,
                         v1::UpdateMapResponse* out = nullptr) {
    v1::UpdateMapResponse response;
    return Call(&v1::PlannerService::Stub::UpdateMap, request,
                out ? out : &response);
  }

  grpc::Status Plan(const v1::PlanInitialRequest& request,
                    v1::PlanInitialResponse* out = nullptr) {
    v1::PlanInitialResponse response;
    return Call(&v1::PlannerService::Stub::PlanInitial, request,
                out ? out : &response);
  }

  grpc::Status Step(const v1::StepRequest& request,
                    v1::StepResponse* out = nullptr) {
    v1::StepResponse response;
    return Call(&v1::PlannerService::Stub::Step, request,
                out ? out : &response);
  }

  // The whole .bt, checking the chunks agree with each other.
  grpc::Status ExportMap(const std::string& id, std::string* bytes,
                         uint32_t chunk_bytes = 0,
                         std::vector<v1::MapChunk>* chunks = nullptr) {
    v1::ExportMapRequest request;
    request.set_vehicle_id(id);
    request.set_chunk_bytes(chunk_bytes);
    grpc::ClientContext ctx;
    Prepare(&ctx, "");
    std::unique_ptr<grpc::ClientReader<v1::MapChunk>> reader =
        stub_->ExportMap(&ctx, request);
    bytes->clear();
    v1::MapChunk chunk;
    while (reader->Read(&chunk)) {
      bytes->append(chunk.data());
      if (chunks) chunks->push_back(chunk);
    }
    return reader->Finish();
  }

  grpc::Status ImportMap(const std::vector<v1::ImportMapRequest>& messages,
                         v1::ImportMapResponse* out) {
    grpc::ClientContext ctx;
    Prepare(&ctx, "");
    std::unique_ptr<grpc::ClientWriter<v1::ImportMapRequest>> writer =
        stub_->ImportMap(&ctx, out);
    for (const v1::ImportMapRequest& m : messages) {
      if (!writer->Write(m)) break;  // the server finished early
    }
    writer->WritesDone();
    return writer->Finish();
  }

  VehicleSnapshot Snapshot(const std::string& id) {
    VehicleSnapshot s;
    grpc::Status got = Get(id, &s.vehicle, /*history_limit=*/1000);
    EXPECT_TRUE(got.ok()) << got.error_message();
    grpc::Status exported = ExportMap(id, &s.map_bt);
    EXPECT_TRUE(exported.ok()) << exported.error_message();
    return s;
  }

  // EXPECTs that the vehicle is as `before` (nothing applied).
  void ExpectUnchanged(const std::string& id, const VehicleSnapshot& before,
                       const std::string& what) {
    VehicleSnapshot after = Snapshot(id);
    EXPECT_TRUE(SameMessage(before.vehicle, after.vehicle))
        << what << ": GetVehicle changed\nbefore: "
        << before.vehicle.status().ShortDebugString()
        << "\nafter: " << after.vehicle.status().ShortDebugString();
    EXPECT_TRUE(before.map_bt == after.map_bt) << what << ": the map changed";
  }

 private:
  std::unique_ptr<PlannerServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::PlannerService::Stub> stub_;
};

}  // namespace blindspot::server::testing

#endif  // BLINDSPOT_TESTS_SERVER_SERVER_TEST_UTIL_H_
