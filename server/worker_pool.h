// WorkerPool: the fixed set of threads that runs the service's planning
// work, so that gRPC's callback threads only dispatch (docs/BUILD-NOTES.md: the
// callback handlers run on a small pool that must not block). A free worker
// takes the oldest planning task (Priority::kPlanning: the calls whose
// answer flies a vehicle, Step and the planning RPCs) before the oldest
// other task (map updates, lifecycle, stats): a Step then waits for at most
// the tasks already running, not for the map updates queued before it.
// Tasks of one priority run in submission order (FIFO). Under sustained
// overload by planning calls the other tasks wait (and fail by their
// deadlines) rather than the planning calls.
//
// SerialQueue: tasks of one vehicle, run one at a time and in order on a
// WorkerPool (a "strand"). A vehicle with many queued calls occupies at most
// one worker, so other vehicles never wait behind it.
//
// Usage:
//   WorkerPool pool(4);
//   pool.Submit([] { ... });          // false once Stop() has begun
//   auto queue = std::make_shared<SerialQueue>(&pool);
//   queue->Submit([] { ... });        // after the previous one of `queue`
//   queue->Submit([] { ... }, WorkerPool::Priority::kPlanning);
//   pool.Stop();                      // runs what is queued, joins
//
// Thread safety: thread-safe. Every accepted task runs exactly once (a
// task that finishes an RPC must run, or gRPC's shutdown would wait for it
// forever): Stop() runs the queued tasks before it returns;
// WorkerPool::Submit after Stop() began refuses the task (returns false) and
// the caller handles it; SerialQueue::Submit then runs its tasks on the
// calling thread instead (only reachable during shutdown). The pool must
// outlive its SerialQueues' tasks.
#ifndef BLINDSPOT_SERVER_WORKER_POOL_H_
#define BLINDSPOT_SERVER_WORKER_POOL_H_

#include <deque>
#include <functional>
#include <memory>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"

namespace blindspot::server {

class WorkerPool {
 public:
  using Task = std::function<void()>;
  enum class Priority { kPlanning, kNormal };

  // Starts `num_threads` (>= 1) workers.
  explicit WorkerPool(int num_threads);
  ~WorkerPool();  // Stop()
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  // Queues `task`; false (task dropped, not run) once Stop() has begun.
  bool Submit(Task task, Priority priority = Priority::kNormal);

  // Refuses new tasks, runs the queued ones, joins the workers. Idempotent.
  // Must not be called from a worker.
  void Stop();

  int num_threads() const { return static_cast<int>(threads_.size()); }
  // Tasks accepted and not yet started.
  int queued() const;

 private:
  void Run();

  mutable absl::Mutex mu_;
  std::deque<Task> planning_tasks_ ABSL_GUARDED_BY(mu_);
  std::deque<Task> tasks_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_;
};

class SerialQueue : public std::enable_shared_from_this<SerialQueue> {
 public:
  explicit SerialQueue(WorkerPool* pool) : pool_(pool) {}
  SerialQueue(const SerialQueue&) = delete;
  SerialQueue& operator=(const SerialQueue&) = delete;

  // Queues `task` after the ones already queued here. Must be called on a
  // SerialQueue owned by a shared_ptr (a queued task keeps it alive). The
  // queue waits for a worker with the highest priority of its queued tasks
  // (priority inheritance): a Step queued behind its vehicle's map update
  // makes that update a planning task too, instead of waiting with it
  // behind every other vehicle's updates.
  void Submit(WorkerPool::Task task,
              WorkerPool::Priority priority = WorkerPool::Priority::kNormal);

  // Whether a planning task waits here (queued, not started): a running
  // task can then leave optional work to later.
  bool PlanningQueued() const;

 private:
  // One turn on a worker: runs the head task unless another turn of this
  // queue is running or nothing is queued (a turn made redundant by a
  // priority boost), then asks for the next turn.
  void RunOne(WorkerPool::Priority turn);
  // Runs the queued tasks here until none is left (the pool refused).
  void RunAllHere();
  // Asks the pool for a turn when one is needed at the queue's priority;
  // returns false when the pool refused (then RunAllHere).
  bool ScheduleIfNeeded() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  WorkerPool::Priority Wanted() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Takes the head task and marks the queue running. Precondition: a task
  // is queued and none runs.
  WorkerPool::Task StartHead() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  struct Entry {
    WorkerPool::Task task;
    WorkerPool::Priority priority;
  };
  WorkerPool* const pool_;
  mutable absl::Mutex mu_;
  std::deque<Entry> tasks_ ABSL_GUARDED_BY(mu_);
  int planning_queued_ ABSL_GUARDED_BY(mu_) = 0;  // kPlanning in tasks_
  bool running_ ABSL_GUARDED_BY(mu_) = false;     // a task of ours runs
  int pending_turns_ ABSL_GUARDED_BY(mu_) = 0;    // turns in the pool
  bool planning_turn_pending_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_WORKER_POOL_H_
