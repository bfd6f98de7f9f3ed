#include "client/load/load_report.h"

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"

namespace blindspot::load {
namespace {

// A small pretty-printing JSON writer (objects, arrays, scalars).
class JsonWriter {
 public:
  void BeginObject() { Open('{'); }
  void EndObject() { Close('}'); }
  void BeginArray() { Open('['); }
  void EndArray() { Close(']'); }
  void Key(const std::string& key) {
    Element();
    Quote(key);
    out_ += ": ";
    after_key_ = true;
  }
  void Number(double x) {
    Element();
    out_ += std::isfinite(x) ? absl::StrFormat("%.9g", x) : "null";
  }
  void Int(int64_t x) {
    Element();
    out_ += absl::StrCat(x);
  }
  void String(const std::string& s) {
    Element();
    Quote(s);
  }
  void Bool(bool b) {
    Element();
    out_ += b ? "true" : "false";
  }
  // Key + value shorthands.
  void Number(const std::string& k, double x) {
    Key(k);
    Number(x);
  }
  void Int(const std::string& k, int64_t x) {
    Key(k);
    Int(x);
  }
  void String(const std::string& k, const std::string& s) {
    Key(k);
    String(s);
  }
  void Bool(const std::string& k, bool b) {
    Key(k);
    Bool(b);
  }
  std::string Take() { return out_ + "\n"; }

 private:
  void Open(char c) {
    Element();
    out_ += c;
    first_.push_back(true);
  }
  void Close(char c) {
    const bool empty = first_.back();
    first_.pop_back();
    if (!empty) Newline();
    out_ += c;
  }
  // Separator and indentation before a value or key (none after a key).
  void Element() {
    if (after_key_) {
      after_key_ = false;
      return;
    }
    if (first_.empty()) return;
    if (!first_.back()) out_ += ',';
    first_.back() = false;
    Newline();
  }
  void Newline() {
    out_ += '\n';
    out_.append(2 * first_.size(), ' ');
  }
  void Quote(const std::string& s) {
    out_ += '"';
    for (unsigned char c : s) {
      switch (c) {
        case '"':
          out_ += "\\\"";
          break;
        case '\\':
          out_ += "\\\\";
          break;
        case '\n':
          out_ += "\\n";
          break;
        case '\t':
          out_ += "\\t";
          break;
        default:
          if (c < 0x20) {
            out_ += absl::StrFormat("\\u%04x", c);
          } else {
            out_ += static_cast<char>(c);
          }
      }
    }
    out_ += '"';
  }

  std::string out_;
  std::vector<bool> first_;
  bool after_key_ = false;
};

void WriteLatency(JsonWriter& w, const LatencySummary& s) {
  w.Number("p50_ms", s.p50_ms);
  w.Number("p90_ms", s.p90_ms);
  w.Number("p99_ms", s.p99_ms);
  w.Number("p999_ms", s.p999_ms);
  w.Number("max_ms", s.max_ms);
  w.Number("min_ms", s.min_ms);
  w.Number("mean_ms", s.mean_ms);
}

// "key": {name: count, ...}
template <typename Map>
void WriteCounts(JsonWriter& w, const char* key, const Map& counts) {
  w.Key(key);
  w.BeginObject();
  for (const auto& [name, n] : counts) w.Int(name, n);
  w.EndObject();
}

// "key": {"p50_ms", "p99_ms", "max_ms"}
void WriteP50P99Max(JsonWriter& w, const char* key, const LatencySummary& s) {
  w.Key(key);
  w.BeginObject();
  w.Number("p50_ms", s.p50_ms);
  w.Number("p99_ms", s.p99_ms);
  w.Number("max_ms", s.max_ms);
  w.EndObject();
}

void WriteRpcs(JsonWriter& w, const LevelReport& level) {
  w.Key("rpcs");
  w.BeginObject();
  for (const auto& [name, r] : level.run.rpcs) {
    w.Key(name);
    w.BeginObject();
    w.Int("calls", r.calls);
    w.Int("ok", r.ok);
    WriteCounts(w, "errors", r.errors);
    w.Number("rate_hz", r.rate_hz);
    WriteLatency(w, r.latency);
    if (r.latency_with_frame.count + r.latency_without_frame.count > 0) {
      for (const auto& [key, part] :
           {std::pair<const char*, const LatencySummary*>{
                "with_frame", &r.latency_with_frame},
            {"without_frame", &r.latency_without_frame}}) {
        w.Key(key);
        w.BeginObject();
        w.Int("calls", part->count);
        WriteLatency(w, *part);
        w.EndObject();
      }
    }
    if (r.timed_calls > 0) {
      w.Int("timed_calls", r.timed_calls);
      w.Number("compute_ms_mean", r.compute_ms_mean);
      w.Number("queue_ms_mean", r.queue_ms_mean);
      w.Number("compute_ms_p50", r.compute.p50_ms);
      w.Number("compute_ms_p99", r.compute.p99_ms);
      w.Number("compute_ms_max", r.compute.max_ms);
      w.Number("queue_ms_p50", r.queue.p50_ms);
      w.Number("queue_ms_p99", r.queue.p99_ms);
      w.Number("queue_ms_max", r.queue.max_ms);
      if (r.latency.mean_ms > 0.0) {
        w.Number("server_share",
                 (r.compute_ms_mean + r.queue_ms_mean) / r.latency.mean_ms);
      }
      w.Key("stages_ms_mean");
      w.BeginObject();
      for (const auto& [stage, ms] : r.stage_ms_mean) w.Number(stage, ms);
      w.EndObject();
    }
    if (level.server.available) {
      auto it = level.server.rpcs.find(name);
      if (it != level.server.rpcs.end()) {
        w.Int("server_calls", it->second.calls);
        w.Number("server_latency_mean_ms", it->second.latency_mean_ms);
      }
    }
    w.EndObject();
  }
  w.EndObject();
}

void WriteLevelDetails(JsonWriter& w, const LevelReport& level) {
  w.Bool("open_loop", !level.run.closed_loop);
  w.Number("duration_s", level.run.duration_s);
  w.Number("elapsed_s", level.run.elapsed_s);
  w.Int("sent", level.run.sent);
  w.Int("incomplete", level.run.incomplete);
  w.Bool("stopped_by_max_calls", level.run.stopped_by_max_calls);
  w.Bool("stopped_by_signal", level.run.stopped_by_signal);
  WriteP50P99Max(w, "send_lag_ms", level.run.send_lag);
  WriteP50P99Max(w, "send_cost_ms", level.run.send_cost);
  w.Number("setup_s", level.setup_s);
  WriteCounts(w, "setup_calls", level.setup_calls);
  w.Key("server_stats");
  w.BeginObject();
  w.Bool("available", level.server.available);
  if (!level.server.available) {
    w.String("reason", level.server.unavailable_reason);
  } else {
    w.Bool("counts_match", level.server.counts_match);
    w.Bool("codes_match", level.server.codes_match);
    w.Int("workers", level.server.workers);
    w.Int("worker_queue_depth_max", level.server.worker_queue_depth_max);
    w.Int("resident_memory_bytes_max",
          static_cast<int64_t>(level.server.resident_memory_bytes_max));
    w.Int("polls", level.server.polls);
    w.Key("rpcs");
    w.BeginObject();
    for (const auto& [name, d] : level.server.rpcs) {
      w.Key(name);
      w.BeginObject();
      w.Int("calls", d.calls);
      WriteCounts(w, "calls_by_code", d.calls_by_code);
      w.Number("latency_mean_ms", d.latency_mean_ms);
      w.EndObject();
    }
    w.EndObject();
  }
  w.EndObject();
  if (level.server_totals) {
    const ServerTotals& t = *level.server_totals;
    w.Key("server_vehicles");
    w.BeginObject();
    w.Int("vehicles", t.vehicles);
    w.Int("map_revisions", static_cast<int64_t>(t.map_revisions));
    w.Int("map_revisions_expected",
          static_cast<int64_t>(t.map_revisions_expected));
    w.Int("plans", t.plans);
    w.Int("replans", t.replans);
    w.Int("switches", t.switches);
    w.Int("emergency_stops", t.emergency_stops);
    w.Int("goals_reached", t.goals_reached);
    w.EndObject();
  }
  if (!level.teardown_error.empty()) {
    w.String("teardown_error", level.teardown_error);
  }
}

int64_t ErrorCount(const LevelReport& level) {
  int64_t n = 0;
  for (const auto& [name, r] : level.run.rpcs) {
    for (const auto& [code, k] : r.errors) n += k;
  }
  return n;
}

std::string Mix(const LoadOptions& o) {
  std::vector<std::string> names;
  for (Rpc rpc : o.mix.only.empty() ? o.mix.cycle : o.mix.only) {
    names.push_back(RpcName(rpc));
  }
  if (!o.mix.only.empty()) {
    return absl::StrCat(absl::StrJoin(names, "+"), " alone");
  }
  return absl::StrCat("UpdateMap + ", absl::StrJoin(names, "+"));
}

}  // namespace

std::string ReportToJson(const LoadReport& report) {
  const LoadOptions& o = report.options;
  JsonWriter w;
  w.BeginObject();
  const LevelReport* level =
      report.levels.empty() ? nullptr : &report.levels[report.reported_level];
  if (level != nullptr) {
    WriteRpcs(w, *level);
    w.Int("vehicles", level->vehicles);
  } else {
    w.Key("rpcs");
    w.BeginObject();
    w.EndObject();
    w.Int("vehicles", 0);
  }
  if (report.capacity_vehicles) {
    w.Int("capacity_vehicles", *report.capacity_vehicles);
  }
  w.String("target", o.target);
  w.String("scenario", report.scenario_name);
  w.String("scenario_file", report.scenario_path);
  w.String("mix", Mix(o));
  w.Number("step_hz", o.step_hz);
  w.Number("map_hz", o.map_hz);
  w.String("depth", absl::StrCat(o.depth_width, "x", o.depth_height));
  w.String("depth_encoding", o.depth_uint16_mm ? "UINT16_MM" : "FLOAT32_M");
  w.Bool("stagger", o.stagger);
  w.Number("deadline_s", o.deadline_s);
  w.String("id_prefix", report.id_prefix);
  if (level != nullptr) WriteLevelDetails(w, *level);
  w.Number("record_s", report.record_s);
  w.Key("flights");
  w.BeginArray();
  for (const FlightSummary& f : report.flights) {
    w.BeginObject();
    w.Int("seed", f.seed);
    w.String("outcome", f.outcome);
    w.Number("lap_s", f.lap_s);
    w.Int("frames", f.frames);
    w.Int("states", f.states);
    w.Int("plans", f.counters.plans);
    w.Int("replans", f.counters.replans);
    w.Int("switches", f.counters.switches);
    w.Number("map_cpu_ms_p50", f.map_cpu.p50_ms);
    w.Number("map_cpu_ms_p99", f.map_cpu.p99_ms);
    w.Number("step_cpu_ms_p50", f.step_cpu.p50_ms);
    w.Number("step_cpu_ms_p99", f.step_cpu.p99_ms);
    w.EndObject();
  }
  w.EndArray();
  // The intrinsic cost of a call (in-process, thread CPU time).
  w.Key("in_process_cpu_ms");
  w.BeginObject();
  for (const auto& [name, s] : {std::pair<const char*, const LatencySummary*>{
                                    "UpdateMap", &report.map_cpu},
                                {"Step", &report.step_cpu}}) {
    w.Key(name);
    w.BeginObject();
    w.Int("count", s->count);
    w.Number("mean_ms", s->mean_ms);
    w.Number("p50_ms", s->p50_ms);
    w.Number("p90_ms", s->p90_ms);
    w.Number("p99_ms", s->p99_ms);
    w.Number("max_ms", s->max_ms);
    w.EndObject();
  }
  w.EndObject();
  if (o.ramp) {
    w.Key("ramp");
    w.BeginObject();
    w.String("rpc", RpcName(report.ramp_rpc));
    w.Number("p99_bound_ms", o.p99_bound_ms);
    w.Key("levels");
    w.BeginArray();
    for (const LevelReport& l : report.levels) {
      w.BeginObject();
      w.Int("vehicles", l.vehicles);
      w.Int("attempt", l.attempt);
      w.Bool("held", l.held);
      w.Number("p99_ms", l.ramp_p99_ms);
      w.Int("errors", ErrorCount(l));
      if (!l.setup_error.empty()) {
        w.String("setup_error", l.setup_error);
      } else {
        WriteRpcs(w, l);
        w.Number("send_lag_p99_ms", l.run.send_lag.p99_ms);
        if (l.server.available) {
          w.Int("worker_queue_depth_max", l.server.worker_queue_depth_max);
        }
      }
      w.EndObject();
    }
    w.EndArray();
    w.EndObject();
  }
  w.EndObject();
  return w.Take();
}

std::string ReportTable(const LoadReport& report) {
  const LoadOptions& o = report.options;
  std::string out;
  if (report.levels.empty()) return "no run\n";
  const LevelReport& level = report.levels[report.reported_level];
  absl::StrAppendFormat(
      &out,
      "blindspot-load: %d vehicles, %s, %s, %.1f s; target %s; scenario %s "
      "(%d flights); %dx%d depth at %g Hz, states at %g Hz\n",
      level.vehicles, o.closed_loop ? "closed loop" : "open loop", Mix(o),
      level.run.duration_s, o.target, report.scenario_name,
      static_cast<int>(report.flights.size()), o.depth_width, o.depth_height,
      o.map_hz, o.step_hz);
  absl::StrAppendFormat(
      &out, "%-18s %8s %7s %9s %9s %9s %9s %9s %9s %10s %11s %9s\n", "rpc",
      "calls", "errors", "rate_hz", "p50_ms", "p90_ms", "p99_ms", "p99.9_ms",
      "max_ms", "compute_ms", "compute_p99", "queue_ms");
  for (const auto& [name, r] : level.run.rpcs) {
    int64_t errors = 0;
    for (const auto& [code, n] : r.errors) errors += n;
    const bool timed = r.timed_calls > 0;
    const std::string compute =
        timed ? absl::StrFormat("%.3f", r.compute_ms_mean) : "-";
    const std::string compute_p99 =
        timed ? absl::StrFormat("%.3f", r.compute.p99_ms) : "-";
    const std::string queue =
        timed ? absl::StrFormat("%.3f", r.queue_ms_mean) : "-";
    absl::StrAppendFormat(
        &out,
        "%-18s %8d %7d %9.1f %9.3f %9.3f %9.3f %9.3f %9.3f %10s %11s %9s\n",
        name, r.calls, errors, r.rate_hz, r.latency.p50_ms, r.latency.p90_ms,
        r.latency.p99_ms, r.latency.p999_ms, r.latency.max_ms, compute,
        compute_p99, queue);
    // A state RPC's calls due with a frame of their vehicle, and the rest.
    if (r.latency_with_frame.count == 0) continue;
    for (const auto& [label, part] :
         {std::pair<const char*, const LatencySummary*>{"  with frame",
                                                        &r.latency_with_frame},
          {"  without frame", &r.latency_without_frame}}) {
      if (part->count == 0) continue;
      absl::StrAppendFormat(
          &out, "%-18s %8d %7s %9s %9.3f %9.3f %9.3f %9.3f %9.3f\n", label,
          part->count, "", "", part->p50_ms, part->p90_ms, part->p99_ms,
          part->p999_ms, part->max_ms);
    }
  }
  for (const auto& [name, r] : level.run.rpcs) {
    for (const auto& [code, n] : r.errors) {
      absl::StrAppendFormat(&out, "  %s: %d x %s\n", name, n, code);
    }
  }
  absl::StrAppendFormat(&out,
                        "sent %d calls; generator send lag p50 %.3f ms, p99 "
                        "%.3f ms, max %.3f ms; cost per send p50 %.3f ms; "
                        "%d incomplete\n",
                        level.run.sent, level.run.send_lag.p50_ms,
                        level.run.send_lag.p99_ms, level.run.send_lag.max_ms,
                        level.run.send_cost.p50_ms, level.run.incomplete);
  if (level.run.stopped_by_signal) {
    out += "stopped early by a signal\n";
  } else if (level.run.stopped_by_max_calls) {
    out += "stopped early: --max_calls reached\n";
  }
  if (level.server.available) {
    absl::StrAppendFormat(
        &out,
        "server: %d workers, worker queue depth max %d, RSS max %.1f MB; "
        "per-RPC calls %s the generator's%s\n",
        level.server.workers, level.server.worker_queue_depth_max,
        level.server.resident_memory_bytes_max / 1e6,
        level.server.counts_match ? "equal" : "DIFFER from",
        level.server.codes_match
            ? " (by status code too)"
            : " (status codes differ: calls past their deadline)");
  } else {
    absl::StrAppendFormat(&out, "server stats: not available (%s)\n",
                          level.server.unavailable_reason);
  }
  absl::StrAppendFormat(
      &out,
      "in-process CPU per call (recorded flights): UpdateMap p50 %.3f p99 "
      "%.3f ms, Step p50 %.3f p99 %.3f max %.3f ms\n",
      report.map_cpu.p50_ms, report.map_cpu.p99_ms, report.step_cpu.p50_ms,
      report.step_cpu.p99_ms, report.step_cpu.max_ms);
  if (o.ramp) {
    absl::StrAppendFormat(&out, "ramp: %s p99 <= %g ms and no errors\n",
                          RpcName(report.ramp_rpc), o.p99_bound_ms);
    for (const LevelReport& l : report.levels) {
      if (!l.setup_error.empty()) {
        absl::StrAppendFormat(&out, "  %5d vehicles: setup failed: %s\n",
                              l.vehicles, l.setup_error);
        continue;
      }
      absl::StrAppendFormat(
          &out, "  %5d vehicles: p99 %9.3f ms, %lld errors: %s%s\n", l.vehicles,
          l.ramp_p99_ms, static_cast<long long>(ErrorCount(l)),
          l.held ? "held" : "exceeded", l.attempt > 0 ? " (retry)" : "");
    }
    absl::StrAppendFormat(&out, "capacity: %d vehicles\n",
                          report.capacity_vehicles.value_or(0));
  }
  return out;
}

}  // namespace blindspot::load
