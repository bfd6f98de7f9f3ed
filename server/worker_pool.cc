#include "server/worker_pool.h"

#include <utility>

namespace blindspot::server {

WorkerPool::WorkerPool(int num_threads) {
  if (num_threads < 1) num_threads = 1;
  threads_.reserve(num_threads);
  for (int i = 0; i < num_threads; ++i) {
    threads_.emplace_back([this] { Run(); });
  }
}

WorkerPool::~WorkerPool() { Stop(); }

bool WorkerPool::Submit(Task task, Priority priority) {
  absl::MutexLock lock(&mu_);
  if (stopping_) return false;
  (priority == Priority::kPlanning ? planning_tasks_ : tasks_)
      .push_back(std::move(task));
  return true;
}

void WorkerPool::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
}

int WorkerPool::queued() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(planning_tasks_.size() + tasks_.size());
}

void WorkerPool::Run() {
  for (;;) {
    Task task;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
        return stopping_ || !planning_tasks_.empty() || !tasks_.empty();
      };
      mu_.Await(absl::Condition(&ready));
      std::deque<Task>& from =
          !planning_tasks_.empty() ? planning_tasks_ : tasks_;
      if (from.empty()) return;  // stopping and drained
      task = std::move(from.front());
      from.pop_front();
    }
    task();
  }
}

void SerialQueue::Submit(WorkerPool::Task task, WorkerPool::Priority priority) {
  bool refused;
  {
    absl::MutexLock lock(&mu_);
    tasks_.push_back(Entry{std::move(task), priority});
    if (priority == WorkerPool::Priority::kPlanning) ++planning_queued_;
    refused = !ScheduleIfNeeded();
  }
  if (refused) RunAllHere();
}

bool SerialQueue::PlanningQueued() const {
  absl::MutexLock lock(&mu_);
  return planning_queued_ > 0;
}

WorkerPool::Priority SerialQueue::Wanted() const {
  return planning_queued_ > 0 ? WorkerPool::Priority::kPlanning
                              : WorkerPool::Priority::kNormal;
}

bool SerialQueue::ScheduleIfNeeded() {
  // A running task asks for the next turn when it ends.
  if (running_ || tasks_.empty()) return true;
  const WorkerPool::Priority wanted = Wanted();
  const bool boost =
      wanted == WorkerPool::Priority::kPlanning && !planning_turn_pending_;
  if (pending_turns_ > 0 && !boost) return true;
  std::shared_ptr<SerialQueue> self = shared_from_this();
  if (!pool_->Submit([self, wanted] { self->RunOne(wanted); }, wanted)) {
    return false;
  }
  ++pending_turns_;
  if (wanted == WorkerPool::Priority::kPlanning) planning_turn_pending_ = true;
  return true;
}

WorkerPool::Task SerialQueue::StartHead() {
  running_ = true;
  if (tasks_.front().priority == WorkerPool::Priority::kPlanning) {
    --planning_queued_;
  }
  WorkerPool::Task task = std::move(tasks_.front().task);
  tasks_.pop_front();
  return task;
}

void SerialQueue::RunOne(WorkerPool::Priority turn) {
  WorkerPool::Task task;
  {
    absl::MutexLock lock(&mu_);
    --pending_turns_;
    if (turn == WorkerPool::Priority::kPlanning) {
      planning_turn_pending_ = false;
    }
    if (running_ || tasks_.empty()) return;  // made redundant by a boost
    task = StartHead();
  }
  task();
  bool refused;
  {
    absl::MutexLock lock(&mu_);
    running_ = false;
    refused = !ScheduleIfNeeded();
  }
  if (refused) RunAllHere();
}

void SerialQueue::RunAllHere() {
  for (;;) {
    WorkerPool::Task task;
    {
      absl::MutexLock lock(&mu_);
      // Another thread is running (and will drain) this queue.
      if (running_ || tasks_.empty()) return;
      task = StartHead();
    }
    task();
    absl::MutexLock lock(&mu_);
    running_ = false;
  }
}

}  // namespace blindspot::server
