// The server under concurrent use: many vehicles from many threads give the
// results the same calls give one by one; deleting a vehicle under load
// does not crash its in-flight calls; a call whose deadline passes (or that
// is cancelled) while queued does no work.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "server/worker_pool.h"
#include "tests/server/server_test_util.h"

namespace blindspot::server {
namespace {

using ::testing::AnyOf;
using ::testing::Eq;
using testing::PlanRequest;
using testing::State;
using testing::TestServer;
using testing::Vec;
using testing::VehicleSnapshot;
using testing::WallUpdate;
using testing::WallWorldConfig;
using Stub = v1::PlannerService::Stub;

const Eigen::Vector3d kStart(0, 0, 1);

// What one vehicle's sequence returned (timings left out: they differ).
struct VehicleRun {
  std::vector<v1::Trajectory> trajectories;
  std::vector<v1::MapUpdate> map_updates;
  std::string map_bt;
  // Every call's code and message (a planner failure must repeat too).
  std::vector<std::string> statuses;
  bool planned = false;
};

Eigen::Vector3d P(const v1::Vec3& v) { return {v.x(), v.y(), v.z()}; }

// The call sequence of vehicle i: one cloud, a plan, a step with a cloud
// seen from where the vehicle then is, a step without, the map.
// `stage` selects one call (0..4) so that threads can interleave vehicles.
void RunStage(TestServer& s, int i, int stage, VehicleRun* run) {
  const std::string id = absl::StrCat("v", i);
  const double wall_x = 2.6 + 0.1 * (i % 5);
  auto check = [&](const grpc::Status& status) {
    run->statuses.push_back(
        absl::StrCat(status.error_code(), " ", status.error_message()));
    return status.ok();
  };
  switch (stage) {
    case 0: {
      check(s.Create(id, WallWorldConfig()));
      v1::UpdateMapResponse r;
      check(s.UpdateMap(WallUpdate(id, wall_x, kStart, 0.0), &r));
      run->map_updates.push_back(r.update());
      break;
    }
    case 1: {
      v1::PlanInitialResponse r;
      run->planned = check(
          s.Plan(PlanRequest(id, kStart, 0.0, Vec(8, (i % 3) - 1.0, 1)), &r));
      run->trajectories.push_back(r.trajectory());
      break;
    }
    case 2: {
      if (!run->planned || run->trajectories[0].samples_size() < 3) return;
      const v1::Trajectory& t = run->trajectories[0];
      v1::StepRequest step;
      step.set_vehicle_id(id);
      *step.mutable_state() = testing::StateAt(t, t.samples(1));
      *step.mutable_point_cloud() =
          testing::WallCloud(wall_x, P(t.samples(1).position_m()));
      step.set_sample_interval_s(0.1);
      v1::StepResponse r;
      check(s.Step(step, &r));
      run->trajectories.push_back(r.trajectory());
      run->map_updates.push_back(r.map_update());
      break;
    }
    case 3: {
      if (!run->planned || run->trajectories[0].samples_size() < 3) return;
      const v1::Trajectory& t = run->trajectories[0];
      v1::StepRequest step;
      step.set_vehicle_id(id);
      *step.mutable_state() = testing::StateAt(t, t.samples(2));
      step.set_sample_interval_s(0.1);
      v1::StepResponse r;
      check(s.Step(step, &r));
      run->trajectories.push_back(r.trajectory());
      break;
    }
    case 4:
      check(s.ExportMap(id, &run->map_bt));
      break;
  }
}
constexpr int kStages = 5;

TEST(ServerConcurrencyTest, ManyVehiclesFromManyThreadsMatchOneByOne) {
  constexpr int kVehicles = 32;
  constexpr int kThreads = 8;
  std::vector<VehicleRun> concurrent(kVehicles);
  {
    ServerOptions options;
    options.workers = 4;
    TestServer s(options);
    ASSERT_TRUE(s.ok());
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&, t] {
        // Round robin over this thread's vehicles, stage by stage.
        for (int stage = 0; stage < kStages; ++stage) {
          for (int i = t; i < kVehicles; i += kThreads) {
            RunStage(s, i, stage, &concurrent[i]);
          }
        }
      });
    }
    for (std::thread& t : threads) t.join();
    EXPECT_EQ(s.server().num_vehicles(), kVehicles);
    s.Stop();
  }
  TestServer fresh;
  ASSERT_TRUE(fresh.ok());
  int planned = 0;
  for (int i = 0; i < kVehicles; ++i) {
    VehicleRun one;
    for (int stage = 0; stage < kStages; ++stage) {
      RunStage(fresh, i, stage, &one);
    }
    planned += one.planned;
    EXPECT_EQ(one.statuses, concurrent[i].statuses) << "vehicle " << i;
    ASSERT_EQ(one.trajectories.size(), concurrent[i].trajectories.size());
    for (size_t k = 0; k < one.trajectories.size(); ++k) {
      EXPECT_TRUE(testing::SameMessage(one.trajectories[k],
                                       concurrent[i].trajectories[k]))
          << "vehicle " << i << " trajectory " << k;
    }
    ASSERT_EQ(one.map_updates.size(), concurrent[i].map_updates.size());
    for (size_t k = 0; k < one.map_updates.size(); ++k) {
      EXPECT_TRUE(testing::SameMessage(one.map_updates[k],
                                       concurrent[i].map_updates[k]))
          << "vehicle " << i << " map update " << k;
    }
    EXPECT_FALSE(one.map_bt.empty());
    EXPECT_TRUE(one.map_bt == concurrent[i].map_bt) << "vehicle " << i;
  }
  // The world is meant to be flyable: most vehicles get their plan (and so
  // the steps after it are compared too).
  EXPECT_GE(planned, kVehicles * 3 / 4);
}

TEST(ServerConcurrencyTest, DeletingUnderLoadDoesNotCrashInFlightCalls) {
  ServerOptions options;
  options.workers = 2;
  TestServer s(options);
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s.Create("busy", WallWorldConfig()).ok());
  std::atomic<bool> stop{false};
  std::atomic<int> unexpected{0};
  std::vector<std::thread> callers;
  for (int t = 0; t < 3; ++t) {
    callers.emplace_back([&, t] {
      double stamp = 0.0;
      while (!stop.load()) {
        stamp += 0.01;
        grpc::Status status =
            s.UpdateMap(WallUpdate("busy", 3.0 + 0.1 * t, kStart, stamp));
        // OK, deleted meanwhile, or (after a re-create) older than the
        // new vehicle's last stamp of another thread.
        if (!status.ok() &&
            status.error_code() != grpc::StatusCode::NOT_FOUND &&
            status.error_code() != grpc::StatusCode::FAILED_PRECONDITION) {
          ++unexpected;
        }
        std::string bytes;
        status = s.ExportMap("busy", &bytes);
        if (!status.ok() &&
            status.error_code() != grpc::StatusCode::NOT_FOUND) {
          ++unexpected;
        }
      }
    });
  }
  v1::DeleteVehicleRequest del;
  del.set_vehicle_id("busy");
  for (int round = 0; round < 10; ++round) {
    v1::DeleteVehicleResponse deleted;
    grpc::Status status = s.Call(&Stub::DeleteVehicle, del, &deleted);
    EXPECT_TRUE(status.ok()) << status.error_message();
    status = s.Create("busy", WallWorldConfig());
    EXPECT_TRUE(status.ok()) << status.error_message();
  }
  stop = true;
  for (std::thread& t : callers) t.join();
  EXPECT_EQ(unexpected.load(), 0);
  EXPECT_EQ(s.server().num_vehicles(), 1);
}

// One worker, kept busy by the test, so that calls wait in the queue.
class QueuedDeadlineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ServerOptions options;
    options.workers = 1;
    server_ = std::make_unique<TestServer>(options);
    ASSERT_TRUE(server_->ok());
    ASSERT_TRUE(server_->Create("uav1", WallWorldConfig()).ok());
    ASSERT_TRUE(server_->UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());
    ASSERT_TRUE(
        server_->Plan(PlanRequest("uav1", kStart, 0.0, Vec(8, 0, 1))).ok());
    before_ = server_->Snapshot("uav1");
  }

  void OccupyTheWorker() {
    ASSERT_TRUE(server_->server().worker_pool_for_testing().Submit([this] {
      busy_.Notify();
      release_.WaitForNotification();
    }));
    busy_.WaitForNotification();
  }
  // The server learns of a client's deadline or cancel asynchronously (its
  // own copy of the deadline runs a transit time behind the client's, a
  // cancel arrives as a stream reset): give it far more than a loopback
  // transit before the queued calls are dequeued and checked. This orders
  // events; nothing is timed or asserted on the clock.
  void ReleaseTheWorker() {
    absl::SleepFor(absl::Milliseconds(100));
    release_.Notify();
  }

  std::unique_ptr<TestServer> server_;
  VehicleSnapshot before_;
  absl::Notification busy_;
  absl::Notification release_;
};

TEST_F(QueuedDeadlineTest, ExpiredWhileQueuedDoesNothing) {
  OccupyTheWorker();
  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = State(kStart + Eigen::Vector3d(0.1, 0, 0), 0.5);
  *step.mutable_point_cloud() = testing::WallCloud(3.5, kStart);
  {
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "", absl::Milliseconds(200));
    v1::StepResponse response;
    grpc::Status status = server_->stub().Step(&ctx, step, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  {
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "", absl::Milliseconds(200));
    v1::UpdateMapResponse response;
    grpc::Status status = server_->stub().UpdateMap(
        &ctx, WallUpdate("uav1", 3.5, kStart, 1.0), &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  {
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "", absl::Milliseconds(200));
    v1::CreateVehicleRequest create;
    create.set_vehicle_id("late");
    v1::CreateVehicleResponse response;
    grpc::Status status =
        server_->stub().CreateVehicle(&ctx, create, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  ReleaseTheWorker();
  // Later calls of the vehicle run after the expired ones (one queue).
  server_->ExpectUnchanged("uav1", before_, "expired while queued");
  v1::ListVehiclesResponse list;
  ASSERT_TRUE(
      server_->Call(&Stub::ListVehicles, v1::ListVehiclesRequest(), &list)
          .ok());
  EXPECT_EQ(list.vehicles_size(), 1);  // "late" was not created
}

// Lifecycle calls run at planning priority: a CreateVehicle that arrives
// behind map updates of three other vehicles (each in its own vehicle
// queue, so all three wait in the pool) is served before them. First in,
// first out it would complete last.
TEST_F(QueuedDeadlineTest, CreateVehicleRunsBeforeQueuedMapUpdates) {
  const std::vector<std::string> ids = {"uav1", "uav2", "uav3"};
  ASSERT_TRUE(server_->Create("uav2", WallWorldConfig()).ok());
  ASSERT_TRUE(server_->Create("uav3", WallWorldConfig()).ok());
  OccupyTheWorker();
  std::atomic<int> completed{0};
  std::vector<int> update_rank(ids.size(), -1);
  std::vector<std::thread> callers;
  for (size_t i = 0; i < ids.size(); ++i) {
    callers.emplace_back([&, i] {
      v1::UpdateMapRequest r = WallUpdate(ids[i], 3.5, kStart, 1.0);
      *r.mutable_point_cloud() = testing::WallCloud(3.5, kStart, 0.02);
      grpc::ClientContext ctx;
      testing::Prepare(&ctx, "", absl::Seconds(30));
      v1::UpdateMapResponse response;
      const grpc::Status status = server_->stub().UpdateMap(&ctx, r, &response);
      EXPECT_TRUE(status.ok()) << status.error_message();
      update_rank[i] = completed++;
    });
  }
  absl::SleepFor(absl::Milliseconds(200));  // order only: updates first
  int create_rank = -1;
  callers.emplace_back([&] {
    const grpc::Status status = server_->Create("late", WallWorldConfig());
    EXPECT_TRUE(status.ok()) << status.error_message();
    create_rank = completed++;
  });
  ReleaseTheWorker();
  for (std::thread& t : callers) t.join();
  EXPECT_LT(create_rank, 3);
  EXPECT_EQ(server_->server().num_vehicles(), 4);
}

TEST_F(QueuedDeadlineTest, CancelledWhileQueuedDoesNothing) {
  OccupyTheWorker();
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(30));
  v1::UpdateMapResponse response;
  std::thread canceller([&ctx] {
    absl::SleepFor(absl::Milliseconds(200));  // order only, not asserted
    ctx.TryCancel();
  });
  grpc::Status status = server_->stub().UpdateMap(
      &ctx, WallUpdate("uav1", 3.5, kStart, 1.0), &response);
  canceller.join();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::CANCELLED);
  ReleaseTheWorker();
  server_->ExpectUnchanged("uav1", before_, "cancelled while queued");
}

TEST(WorkerPoolTest, SerialQueueRunsInOrderOneAtATime) {
  WorkerPool pool(4);
  auto queue = std::make_shared<SerialQueue>(&pool);
  std::vector<int> order;
  std::atomic<int> running{0};
  std::atomic<int> overlaps{0};
  absl::Notification done;
  constexpr int kTasks = 200;
  for (int i = 0; i < kTasks; ++i) {
    queue->Submit([&, i] {
      if (running.fetch_add(1) != 0) ++overlaps;
      order.push_back(i);  // safe only if one at a time
      running.fetch_sub(1);
      if (i == kTasks - 1) done.Notify();
    });
  }
  ASSERT_TRUE(done.WaitForNotificationWithTimeout(absl::Seconds(30)));
  EXPECT_EQ(overlaps.load(), 0);
  ASSERT_EQ(order.size(), static_cast<size_t>(kTasks));
  for (int i = 0; i < kTasks; ++i) EXPECT_EQ(order[i], i);
}

// Returns once the only worker of `pool` runs a task that waits for
// `release`, so that what is submitted next waits in the queue.
void OccupyTheOnlyWorker(WorkerPool& pool, absl::Notification& release) {
  // Shared: the task may still be inside Notify() when the wait returns.
  auto started = std::make_shared<absl::Notification>();
  ASSERT_TRUE(pool.Submit([started, &release] {
    started->Notify();
    release.WaitForNotification();
  }));
  ASSERT_TRUE(started->WaitForNotificationWithTimeout(absl::Seconds(30)));
}

TEST(WorkerPoolTest, PlanningTasksRunBeforeOlderNormalOnes) {
  WorkerPool pool(1);
  absl::Notification release;
  ASSERT_NO_FATAL_FAILURE(OccupyTheOnlyWorker(pool, release));
  absl::Mutex mu;
  std::vector<std::string> order;
  auto record = [&](std::string name) {
    return [&, name] {
      absl::MutexLock lock(&mu);
      order.push_back(name);
    };
  };
  // Queued while the only worker is busy.
  ASSERT_TRUE(pool.Submit(record("normal 1")));
  ASSERT_TRUE(
      pool.Submit(record("planning 1"), WorkerPool::Priority::kPlanning));
  ASSERT_TRUE(pool.Submit(record("normal 2")));
  ASSERT_TRUE(
      pool.Submit(record("planning 2"), WorkerPool::Priority::kPlanning));
  EXPECT_EQ(pool.queued(), 4);
  release.Notify();
  pool.Stop();
  EXPECT_EQ(order, (std::vector<std::string>{"planning 1", "planning 2",
                                             "normal 1", "normal 2"}));
}

TEST(WorkerPoolTest, SerialQueueKeepsItsOrderAndInheritsPriority) {
  WorkerPool pool(1);
  absl::Notification release;
  ASSERT_NO_FATAL_FAILURE(OccupyTheOnlyWorker(pool, release));
  absl::Mutex mu;
  std::vector<std::string> order;
  absl::Notification all_ran;
  auto record = [&](std::string name) {
    return [&, name] {
      absl::MutexLock lock(&mu);
      order.push_back(name);
      if (order.size() == 4) all_ran.Notify();
    };
  };
  auto a = std::make_shared<SerialQueue>(&pool);
  auto b = std::make_shared<SerialQueue>(&pool);
  auto c = std::make_shared<SerialQueue>(&pool);
  // Vehicle c: a map update; vehicle a: a map update, then a Step; vehicle
  // b: a Step, sent last.
  c->Submit(record("c update"));
  a->Submit(record("a update"));
  a->Submit(record("a step"), WorkerPool::Priority::kPlanning);
  b->Submit(record("b step"), WorkerPool::Priority::kPlanning);
  release.Notify();
  // (Stop() now would run the rest in shutdown order: wait for them.)
  ASSERT_TRUE(all_ran.WaitForNotificationWithTimeout(absl::Seconds(30)));
  pool.Stop();
  // a's Step never overtakes a's own update, but lends it its priority: a's
  // update runs before c's older one, and before b's later Step; a's Step
  // then queues after b's.
  EXPECT_EQ(order, (std::vector<std::string>{"a update", "b step", "a step",
                                             "c update"}));
}

TEST(WorkerPoolTest, StopRunsQueuedTasksAndRefusesNewOnes) {
  auto pool = std::make_unique<WorkerPool>(1);
  absl::Notification release;
  std::atomic<int> ran{0};
  ASSERT_TRUE(pool->Submit([&] { release.WaitForNotification(); }));
  for (int i = 0; i < 5; ++i) ASSERT_TRUE(pool->Submit([&] { ++ran; }));
  std::thread stopper([&] { pool->Stop(); });
  release.Notify();
  stopper.join();
  EXPECT_EQ(ran.load(), 5);
  EXPECT_FALSE(pool->Submit([&] { ++ran; }));
  // A serial queue on a stopped pool runs its task on the caller.
  auto queue = std::make_shared<SerialQueue>(pool.get());
  queue->Submit([&] { ++ran; });
  EXPECT_EQ(ran.load(), 6);
}

}  // namespace
}  // namespace blindspot::server
