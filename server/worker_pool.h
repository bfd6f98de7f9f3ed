// WorkerPool: the fixed set of threads that runs the service's planning
// work, so that gRPC's callback threads only dispatch (BUILD-NOTES.md: the
// callback handlers run on a small pool that must not block). Tasks run in
// submission order (FIFO) on the first free worker.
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

  // Starts `num_threads` (>= 1) workers.
  explicit WorkerPool(int num_threads);
  ~WorkerPool();  // Stop()
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  // Queues `task`; false (task dropped, not run) once Stop() has begun.
  bool Submit(Task task);

  // Refuses new tasks, runs the queued ones, joins the workers. Idempotent.
  // Must not be called from a worker.
  void Stop();

  int num_threads() const { return static_cast<int>(threads_.size()); }
  // Tasks accepted and not yet started.
  int queued() const;

 private:
  void Run();

  mutable absl::Mutex mu_;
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
  // SerialQueue owned by a shared_ptr (a queued task keeps it alive).
  void Submit(WorkerPool::Task task);

 private:
  // Runs one task, then hands the next one back to the pool (so one busy
  // vehicle does not keep a worker to itself).
  void RunOne();
  // Runs the queued tasks here until none is left (the pool refused).
  void RunAllHere();

  WorkerPool* const pool_;
  absl::Mutex mu_;
  std::deque<WorkerPool::Task> tasks_ ABSL_GUARDED_BY(mu_);
  bool scheduled_ ABSL_GUARDED_BY(mu_) = false;  // a RunOne is in the pool
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_WORKER_POOL_H_
