// Tests of build/bin/blindspot-cli (client/cli_main.cc): the binary is run
// (popen) against the real server in-process on 127.0.0.1; outputs are
// parsed back (JSON into the response messages) and exit codes checked.
#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/time.h"
#include "blindspot/v1/planner.pb.h"
#include "client/client.h"
#include "gmock/gmock.h"
#include "google/protobuf/util/json_util.h"
#include "gtest/gtest.h"
#include "server/server.h"
#include "tests/testing/shell.h"

#ifndef BLINDSPOT_CLI_PATH
#error "BLINDSPOT_CLI_PATH must name the blindspot-cli binary"
#endif

namespace blindspot {
namespace {

using ::testing::HasSubstr;
using ::testing::StartsWith;

using testing::CliResult;
using testing::Quote;
using testing::ReadAll;
using testing::WriteAll;

template <typename Message>
Message FromJson(const std::string& json) {
  Message message;
  google::protobuf::util::Status status =
      google::protobuf::util::JsonStringToMessage(json, &message);
  EXPECT_TRUE(status.ok()) << status.ToString() << "\n" << json;
  return message;
}

class CliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    server::ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    options.workers = 2;
    // The CLI's calls pass only if it sends the routing header.
    options.require_routing_header = true;
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
        server::PlannerServer::BuildAndStart(options);
    ASSERT_TRUE(s.ok()) << s.status();
    server_ = std::move(*s);
    dir_ = ::testing::TempDir() + "/cli_test_" +
           ::testing::UnitTest::GetInstance()->current_test_info()->name();
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Shutdown(absl::Seconds(1)).IgnoreError();
  }

  // Runs the CLI with --target set to the server (unless `target` is given).
  CliResult Run(const std::vector<std::string>& args,
                const std::string& target = "") {
    return testing::RunCli(BLINDSPOT_CLI_PATH,
                           target.empty() ? server_->address() : target, args,
                           dir_ + "/stderr.txt");
  }

  std::string Path(const std::string& name) const { return dir_ + "/" + name; }

  // A 2 m x 2 m wall at x = 3 (41 x 41 points) with comments and an extra
  // column, as a scanner might write it.
  std::string WriteWall(int* points) {
    std::string xyz = "# wall at x = 3\n";
    *points = 0;
    for (int i = 0; i <= 40; ++i) {
      for (int k = 0; k <= 40; ++k) {
        absl::StrAppend(&xyz, "3 ", -1.0 + 0.05 * i, " ", 0.05 * k, " 0.9\n");
        ++*points;
      }
    }
    const std::string path = Path("wall.xyz");
    WriteAll(path, xyz);
    return path;
  }

  std::unique_ptr<server::PlannerServer> server_;
  std::string dir_;
};

TEST_F(CliTest, VehicleFlowFromCreateToDelete) {
  CliResult r = Run({"create", "uav1"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, StartsWith("created vehicle uav1\n"));

  r = Run({"--format=json", "create", "uav1"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto again = FromJson<v1::CreateVehicleResponse>(r.out);
  EXPECT_FALSE(again.created());
  EXPECT_EQ(again.vehicle().vehicle_id(), "uav1");
  // Proto field names, not lowerCamelCase.
  EXPECT_THAT(r.out, HasSubstr("\"vehicle_id\""));

  int points = 0;
  const std::string wall = WriteWall(&points);
  r = Run({"--format=json", "import-cloud", "uav1", wall, "--origin=0,0,1",
           "--stamp_s=0"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto update = FromJson<v1::UpdateMapResponse>(r.out);
  EXPECT_EQ(update.update().stats().points_in(), points);
  EXPECT_GE(update.update().map_revision(), 1u);

  r = Run({"--format=json", "plan", "uav1", "--from=0,0,1", "--goal=2,0,1",
           "--stamp_s=0.1", "--samples_s=0.25"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto plan = FromJson<v1::PlanInitialResponse>(r.out);
  EXPECT_EQ(plan.trajectory().start_stamp_s(), 0.1);
  ASSERT_GE(plan.trajectory().samples_size(), 2);
  EXPECT_EQ(plan.trajectory().samples(1).t_s(), 0.25);
  EXPECT_EQ(plan.trajectory().samples(0).position_m().z(), 1.0);

  r = Run({"plan", "uav1", "--from=0,0,1", "--goal=2,0,1", "--stamp_s=0.2",
           "--samples_s=0.5"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, StartsWith("trajectory "));
  EXPECT_THAT(r.out, HasSubstr("start stamp 0.200 s"));
  EXPECT_THAT(r.out, HasSubstr("t_s"));
  EXPECT_THAT(r.out, HasSubstr("speed_mps"));
  EXPECT_THAT(r.out, HasSubstr("local goal (2.000, 0.000, 1.000)"));

  r = Run({"get", "uav1", "--history=5"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, StartsWith("vehicle uav1: mode FRAMEWORK"));
  EXPECT_THAT(r.out, HasSubstr(": PLAN_INITIAL"));
  r = Run({"--format=json", "get", "uav1", "--history=1"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto vehicle = FromJson<v1::Vehicle>(r.out);
  EXPECT_EQ(vehicle.history_size(), 1);
  EXPECT_TRUE(vehicle.status().has_trajectory());

  r = Run({"classify", "uav1", "--at=0,0,1", "--stamp_s=0.3"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, StartsWith("occlusion "));

  r = Run({"--format=json", "best", "uav1", "--at=0,0,1", "--stamp_s=0.3"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(FromJson<v1::GetBestCandidateResponse>(r.out).decision().kind(),
            v1::SWITCH_KIND_UNSPECIFIED);

  r = Run({"--format=json", "step", "uav1", "--at=0,0,1", "--stamp_s=0.4",
           "--cloud=" + wall, "--origin=0,0,1"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto step = FromJson<v1::StepResponse>(r.out);
  EXPECT_EQ(step.map_update().stats().points_in(), points);
  EXPECT_NE(step.trajectory().trajectory_id(), 0u);

  const std::string bt = Path("uav1.bt");
  r = Run({"export-map", "uav1", bt});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  // The file holds what the client library reads.
  ClientOptions options;
  options.target = server_->address();
  absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
  ASSERT_TRUE(client.ok());
  absl::StatusOr<std::string> exported = (*client)->ExportMap("uav1");
  ASSERT_TRUE(exported.ok()) << exported.status();
  EXPECT_EQ(ReadAll(bt), *exported);
  EXPECT_THAT(r.out, HasSubstr(absl::StrCat(exported->size(), " bytes")));

  ASSERT_EQ(Run({"create", "uav2"}).exit_code, 0);
  r = Run({"--format=json", "import-map", "uav2", bt});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(FromJson<v1::ImportMapResponse>(r.out).bytes_received(),
            exported->size());

  r = Run({"--format=json", "list"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto list = FromJson<v1::ListVehiclesResponse>(r.out);
  ASSERT_EQ(list.vehicles_size(), 2);
  EXPECT_EQ(list.vehicles(0).vehicle_id(), "uav1");
  EXPECT_EQ(list.vehicles(1).vehicle_id(), "uav2");

  r = Run({"delete", "uav1"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.out, "deleted vehicle uav1\n");

  r = Run({"get", "uav1"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, StartsWith("blindspot-cli: NOT_FOUND: "));
  EXPECT_THAT(r.err, HasSubstr("uav1"));
  EXPECT_TRUE(r.out.empty());
}

TEST_F(CliTest, CreateReadsAVehicleConfigFile) {
  const std::string config = Path("config.json");
  WriteAll(config,
           R"({"mode": "PLANNER_MODE_OPTIMISTIC",
               "limits": {"max_speed_mps": 2.5}})");
  CliResult r = Run({"--format=json", "create", "uav1", "--config=" + config});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto created = FromJson<v1::CreateVehicleResponse>(r.out);
  EXPECT_TRUE(created.created());
  EXPECT_EQ(created.vehicle().config().mode(), v1::PLANNER_MODE_OPTIMISTIC);
  EXPECT_EQ(created.vehicle().config().limits().max_speed_mps(), 2.5);

  WriteAll(config, R"({"mode": "PLANNER_MODE_OPTIMISTIC", "speed": 3})");
  r = Run({"create", "uav2", "--config=" + config});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--config=" + config));
}

TEST_F(CliTest, UsageErrorsExitTwoNamingTheArgument) {
  CliResult r = Run({"plan", "uav1"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, StartsWith("blindspot-cli: plan: --goal is required"));
  EXPECT_THAT(r.err, HasSubstr("usage: blindspot-cli"));

  r = Run({"plan", "uav1", "--goal=1,2"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--goal=1,2"));

  r = Run({"frobnicate"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("unknown command \"frobnicate\""));

  r = Run({"list", "--goal=1,2,3"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--goal does not apply"));

  r = Run({"--colour=red", "list"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("unknown flag --colour"));

  r = Run({"--format=yaml", "list"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--format=yaml"));

  r = Run({"get"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("get: missing VEHICLE"));

  r = Run({"delete", "uav1", "uav2"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("unexpected argument \"uav2\""));

  const std::string bad = Path("bad.xyz");
  WriteAll(bad, "1 2 3\n# fine\n4 5\n");
  r = Run({"import-cloud", "uav1", bad, "--origin=0,0,1"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr(bad + ": line 3: expected \"x y z\""));

  r = Run({"import-cloud", "uav1", bad});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--origin is required"));

  // Nothing reached the server.
  EXPECT_EQ(server_->num_vehicles(), 0);
}

TEST_F(CliTest, HealthAndAnUnreachableServer) {
  CliResult r = Run({"health"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.out, "SERVING\n");

  r = Run({"health", "no.such.Service"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, StartsWith("blindspot-cli: NOT_FOUND: "));

  // Port 1 on loopback: nothing listens (it is privileged).
  r = Run({"--deadline_s=5", "list"}, "127.0.0.1:1");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, StartsWith("blindspot-cli: UNAVAILABLE: "));
}

}  // namespace
}  // namespace blindspot
