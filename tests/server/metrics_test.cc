// Server metrics (server/metrics.h, server/metrics_http.h): bucket
// placement, RPC names, counts by status code after a known mix of calls,
// GetServerStats' vehicles and their maps, the Prometheus text parsed back
// against GetServerStats, the replica header on every kind of response,
// GET /healthz, and the option checks of metrics_listen and replica_id.
#include "server/metrics.h"

#include <arpa/inet.h>
#include <gmock/gmock.h>
#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <octomap/OcTree.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "server/metrics_http.h"
#include "tests/server/server_test_util.h"

// After Eigen (server_test_util.h): httplib.h brings <resolv.h>, whose
// `_res` macro breaks Eigen's parameters of that name.
#include <httplib.h>

namespace blindspot::server {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using testing::TestServer;
using testing::WallUpdate;
using testing::WallWorldConfig;

const Eigen::Vector3d kStart(0, 0, 1);

// ------------------------------------------------------------ histogram

TEST(LatencyBucketTest, ABoundFallsInItsOwnBucketAndAboveItInTheNext) {
  ASSERT_EQ(kLatencyBuckets, 18);
  for (int i = 0; i < static_cast<int>(kLatencyBucketBoundsMs.size()); ++i) {
    const double bound = kLatencyBucketBoundsMs[i];
    EXPECT_EQ(LatencyBucketIndex(bound), i) << bound;
    EXPECT_EQ(LatencyBucketIndex(std::nextafter(bound, 1e300)), i + 1) << bound;
    EXPECT_EQ(LatencyBucketIndex(std::nextafter(bound, 0.0)), i) << bound;
  }
  EXPECT_EQ(LatencyBucketIndex(0.0), 0);
  EXPECT_EQ(LatencyBucketIndex(-3.0), 0);
  EXPECT_EQ(LatencyBucketIndex(1e9), 17);
  EXPECT_EQ(LatencyBucketIndex(std::numeric_limits<double>::infinity()), 17);
  EXPECT_EQ(LatencyBucketIndex(std::nan("")), 17);
}

TEST(RpcMetricsTest, RecordsLandInTheirBucketsWithExactSumAndCodes) {
  RpcMetrics metrics({"/blindspot.v1.PlannerService/Step"});
  // 0.05 (bucket 0), 0.5 (3), 0.75 (4), 10000 (16), 20000 (+Inf, 17).
  metrics.Record("Step", grpc::StatusCode::OK, 0.05);
  metrics.Record("Step", grpc::StatusCode::OK, 0.5);
  metrics.Record("Step", grpc::StatusCode::NOT_FOUND, 0.75);
  metrics.Record("Step", grpc::StatusCode::DEADLINE_EXCEEDED, 10000);
  metrics.Record("Step", grpc::StatusCode::OK, 20000);
  v1::ServerStats stats;
  metrics.FillRpcStats(&stats);
  ASSERT_EQ(stats.rpcs_size(), 1);  // "unknown" only once it was called
  const v1::RpcStats& step = stats.rpcs(0);
  EXPECT_EQ(step.rpc(), "Step");
  std::vector<uint64_t> expected(18, 0);
  expected[0] = expected[3] = expected[4] = expected[16] = expected[17] = 1;
  EXPECT_EQ(std::vector<uint64_t>(step.latency().counts().begin(),
                                  step.latency().counts().end()),
            expected);
  EXPECT_EQ(std::vector<double>(step.latency().upper_bounds_ms().begin(),
                                step.latency().upper_bounds_ms().end()),
            std::vector<double>(kLatencyBucketBoundsMs.begin(),
                                kLatencyBucketBoundsMs.end()));
  EXPECT_EQ(step.latency().count(), 5u);
  // Kept as integer nanoseconds: exact for these values.
  EXPECT_DOUBLE_EQ(step.latency().sum_ms(), 0.05 + 0.5 + 0.75 + 10000 + 20000);
  EXPECT_EQ(step.calls_by_code().size(), 3u);
  EXPECT_EQ(step.calls_by_code().at("OK"), 3u);
  EXPECT_EQ(step.calls_by_code().at("NOT_FOUND"), 1u);
  EXPECT_EQ(step.calls_by_code().at("DEADLINE_EXCEEDED"), 1u);

  metrics.Record("NoSuchRpc", grpc::StatusCode::UNIMPLEMENTED, 1.0);
  v1::ServerStats again;
  metrics.FillRpcStats(&again);
  ASSERT_EQ(again.rpcs_size(), 2);
  EXPECT_EQ(again.rpcs(0).rpc(), "Step");
  EXPECT_EQ(again.rpcs(1).rpc(), kUnknownRpc);
  EXPECT_EQ(again.rpcs(1).calls_by_code().at("UNIMPLEMENTED"), 1u);
}

TEST(RpcMetricsTest, NamesOfMethods) {
  EXPECT_EQ(RpcNameOf("/blindspot.v1.PlannerService/Step"), "Step");
  EXPECT_EQ(RpcNameOf("/grpc.health.v1.Health/Check"),
            "grpc.health.v1.Health/Check");
  EXPECT_EQ(
      RpcNameOf(
          "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"),
      "grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo");
  EXPECT_EQ(RpcNameOf(""), kUnknownRpc);
  EXPECT_EQ(RpcNameOf("Step"), kUnknownRpc);
  EXPECT_EQ(RpcNameOf("/blindspot.v1.PlannerService/"), kUnknownRpc);
  // Every PlannerService method, health and reflection are counted apart.
  const std::vector<std::string> methods = ServedMethods();
  EXPECT_THAT(methods, ::testing::Contains("/blindspot.v1.PlannerService/"
                                           "GetServerStats"));
  EXPECT_THAT(methods, ::testing::Contains("/blindspot.v1.PlannerService/"
                                           "Step"));
  EXPECT_THAT(methods, ::testing::Contains("/grpc.health.v1.Health/Check"));
  EXPECT_EQ(methods.size(), 13u + 3u);  // 13 PlannerService RPCs
}

// ---------------------------------------------------- exposition parser

// One sample of the text format: name{labels} value.
struct Sample {
  std::string name;
  std::map<std::string, std::string> labels;
  double value = 0.0;
};

struct Exposition {
  std::vector<Sample> samples;
  std::map<std::string, std::string> help;  // family -> text
  std::map<std::string, std::string> type;  // family -> type
  std::vector<std::string> errors;

  // The value of the one sample with `name` and `labels`; NaN (and an
  // error) when there is not exactly one.
  double Value(const std::string& name,
               const std::map<std::string, std::string>& labels = {}) {
    const Sample* found = nullptr;
    int n = 0;
    for (const Sample& s : samples) {
      if (s.name == name && s.labels == labels) {
        found = &s;
        ++n;
      }
    }
    if (n != 1) {
      errors.push_back(absl::StrCat(n, " samples of ", name));
      return std::nan("");
    }
    return found->value;
  }
  std::vector<const Sample*> All(const std::string& name) const {
    std::vector<const Sample*> out;
    for (const Sample& s : samples) {
      if (s.name == name) out.push_back(&s);
    }
    return out;
  }
};

// The family of a sample name (histogram suffixes removed when the base
// is declared a histogram).
std::string FamilyOf(const std::string& name, const Exposition& e) {
  for (const char* suffix : {"_bucket", "_sum", "_count"}) {
    const std::string s(suffix);
    if (name.size() > s.size() &&
        name.compare(name.size() - s.size(), s.size(), s) == 0) {
      const std::string base = name.substr(0, name.size() - s.size());
      auto it = e.type.find(base);
      if (it != e.type.end() && it->second == "histogram") return base;
    }
  }
  return name;
}

// Parses the Prometheus text format 0.0.4 as far as this server writes it;
// problems go to errors.
Exposition Parse(const std::string& text) {
  Exposition e;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.empty()) continue;
    if (line[0] == '#') {
      std::istringstream words(line.substr(1));
      std::string kind, family;
      words >> kind >> family;
      std::string rest;
      std::getline(words, rest);
      if (!rest.empty() && rest[0] == ' ') rest = rest.substr(1);
      if (kind == "HELP") e.help[family] = rest;
      if (kind == "TYPE") e.type[family] = rest;
      continue;
    }
    Sample s;
    size_t i = 0;
    while (i < line.size() && line[i] != '{' && line[i] != ' ') ++i;
    s.name = line.substr(0, i);
    if (i < line.size() && line[i] == '{') {
      ++i;
      while (i < line.size() && line[i] != '}') {
        const size_t eq = line.find('=', i);
        if (eq == std::string::npos || eq + 1 >= line.size() ||
            line[eq + 1] != '"') {
          e.errors.push_back("bad label in: " + line);
          break;
        }
        const std::string key = line.substr(i, eq - i);
        std::string value;
        size_t j = eq + 2;
        for (; j < line.size() && line[j] != '"'; ++j) {
          if (line[j] == '\\' && j + 1 < line.size()) {
            ++j;
            value += line[j] == 'n' ? '\n' : line[j];
          } else {
            value += line[j];
          }
        }
        s.labels[key] = value;
        i = j + 1;
        if (i < line.size() && line[i] == ',') ++i;
      }
      ++i;  // '}'
    }
    if (i >= line.size() || line[i] != ' ') {
      e.errors.push_back("no value in: " + line);
      continue;
    }
    const std::string value = line.substr(i + 1);
    if (value == "+Inf") {
      s.value = std::numeric_limits<double>::infinity();
    } else {
      char* end = nullptr;
      s.value = std::strtod(value.c_str(), &end);
      if (end == value.c_str() || *end != '\0') {
        e.errors.push_back("bad value in: " + line);
      }
    }
    const std::string family = FamilyOf(s.name, e);
    if (e.help.count(family) == 0 || e.type.count(family) == 0) {
      e.errors.push_back("no HELP/TYPE before " + s.name);
    }
    e.samples.push_back(std::move(s));
  }
  return e;
}

TEST(PrometheusTextTest, LabelValuesAreEscapedAndParseBack) {
  v1::ServerStats stats;
  stats.set_replica_id("r\"1\\\n");
  stats.set_live_vehicles(1);
  v1::VehicleStats* vehicle = stats.add_vehicles();
  vehicle->set_vehicle_id("a\"b\\c\nd");
  vehicle->set_map_known_cells(7);
  vehicle->set_map_memory_bytes(4096);
  v1::RpcStats* rpc = stats.add_rpcs();
  rpc->set_rpc("Step");
  (*rpc->mutable_calls_by_code())["OK"] = 2;
  for (double b : kLatencyBucketBoundsMs) {
    rpc->mutable_latency()->add_upper_bounds_ms(b);
  }
  for (int i = 0; i < kLatencyBuckets; ++i) {
    rpc->mutable_latency()->add_counts(i == 5 ? 2 : 0);
  }
  rpc->mutable_latency()->set_count(2);
  rpc->mutable_latency()->set_sum_ms(3.25);

  const std::string text = RenderPrometheusText(stats);
  EXPECT_THAT(text, HasSubstr("{vehicle=\"a\\\"b\\\\c\\nd\"} 7\n"));
  Exposition e = Parse(text);
  EXPECT_EQ(
      e.Value("blindspot_vehicle_map_known_cells", {{"vehicle", "a\"b\\c\nd"}}),
      7);
  EXPECT_EQ(e.Value("blindspot_replica_info", {{"replica", "r\"1\\\n"}}), 1);
  // Cumulative buckets: 0 below bucket 5 (le="2.5"), 2 from it on.
  EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_bucket",
                    {{"rpc", "Step"}, {"le", "1"}}),
            0);
  EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_bucket",
                    {{"rpc", "Step"}, {"le", "2.5"}}),
            2);
  EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_bucket",
                    {{"rpc", "Step"}, {"le", "+Inf"}}),
            2);
  EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_sum", {{"rpc", "Step"}}), 3.25);
  EXPECT_EQ(e.type["blindspot_rpc_latency_ms"], "histogram");
  EXPECT_EQ(e.type["blindspot_rpc_calls_total"], "counter");
  EXPECT_EQ(e.type["blindspot_live_vehicles"], "gauge");
  EXPECT_THAT(e.errors, ElementsAre());
}

// ----------------------------------------------------------- the server

ServerOptions MetricsOptions(const std::string& replica_id = "replica-7") {
  ServerOptions options;
  options.replica_id = replica_id;
  options.metrics_listen = "127.0.0.1:0";
  return options;
}

v1::ServerStats GetStats(TestServer& s, bool include_vehicles) {
  v1::GetServerStatsRequest request;
  request.set_include_vehicles(include_vehicles);
  v1::ServerStats stats;
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "");
  grpc::Status status = s.stub().GetServerStats(&ctx, request, &stats);
  EXPECT_TRUE(status.ok()) << status.error_message();
  return stats;
}

const v1::RpcStats* FindRpc(const v1::ServerStats& stats,
                            const std::string& rpc) {
  for (const v1::RpcStats& r : stats.rpcs()) {
    if (r.rpc() == rpc) return &r;
  }
  return nullptr;
}

std::map<std::string, uint64_t> Codes(const v1::ServerStats& stats,
                                      const std::string& rpc) {
  const v1::RpcStats* r = FindRpc(stats, rpc);
  if (r == nullptr) return {{"<no such rpc>", 0}};
  return std::map<std::string, uint64_t>(r->calls_by_code().begin(),
                                         r->calls_by_code().end());
}

grpc::Status HealthCheck(TestServer& s, const std::string& service,
                         std::string* replica_header = nullptr) {
  auto health = grpc::health::v1::Health::NewStub(s.channel());
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(10));
  grpc::health::v1::HealthCheckRequest request;
  request.set_service(service);
  grpc::health::v1::HealthCheckResponse response;
  grpc::Status status = health->Check(&ctx, request, &response);
  if (replica_header != nullptr) {
    auto it = ctx.GetServerInitialMetadata().find(kReplicaHeader);
    *replica_header = it == ctx.GetServerInitialMetadata().end()
                          ? "<none>"
                          : std::string(it->second.data(), it->second.size());
  }
  return status;
}

// A unary call of `method` through the generic stub (an empty request).
grpc::Status GenericUnary(TestServer& s, const std::string& method) {
  grpc::GenericStub generic(s.channel());
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(10));
  grpc::ByteBuffer request;
  grpc::Slice empty("");
  request = grpc::ByteBuffer(&empty, 1);
  grpc::ByteBuffer response;
  absl::Notification done;
  grpc::Status result;
  generic.UnaryCall(&ctx, method, grpc::StubOptions(), &request, &response,
                    [&](grpc::Status status) {
                      result = status;
                      done.Notify();
                    });
  done.WaitForNotification();
  return result;
}

// One ServerReflectionInfo exchange (list_services) through the generic
// stub; its status.
grpc::Status ReflectionListServices(TestServer& s) {
  const google::protobuf::DescriptorPool* pool =
      google::protobuf::DescriptorPool::generated_pool();
  const google::protobuf::Descriptor* request_type =
      pool->FindMessageTypeByName(
          "grpc.reflection.v1alpha.ServerReflectionRequest");
  if (request_type == nullptr) return grpc::Status(grpc::INTERNAL, "no type");
  std::unique_ptr<google::protobuf::Message> request(
      google::protobuf::MessageFactory::generated_factory()
          ->GetPrototype(request_type)
          ->New());
  request->GetReflection()->SetString(
      request.get(), request_type->FindFieldByName("list_services"), "*");
  grpc::GenericStub generic(s.channel());
  grpc::ClientContext ctx;
  testing::Prepare(&ctx, "", absl::Seconds(10));
  grpc::CompletionQueue cq;
  auto call = generic.PrepareCall(
      &ctx, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
      &cq);
  auto step = [&cq](intptr_t expected) {
    void* tag = nullptr;
    bool ok = false;
    const auto deadline = absl::ToChronoTime(absl::Now() + absl::Seconds(10));
    return cq.AsyncNext(&tag, &ok, deadline) ==
               grpc::CompletionQueue::GOT_EVENT &&
           ok && reinterpret_cast<intptr_t>(tag) == expected;
  };
  grpc::Status status(grpc::INTERNAL, "the exchange did not complete");
  call->StartCall(reinterpret_cast<void*>(1));
  if (step(1)) {
    grpc::Slice slice(request->SerializeAsString());
    grpc::ByteBuffer send(&slice, 1);
    call->Write(send, reinterpret_cast<void*>(2));
    grpc::ByteBuffer received;
    if (step(2)) {
      call->WritesDone(reinterpret_cast<void*>(3));
      if (step(3)) {
        call->Read(&received, reinterpret_cast<void*>(4));
        if (step(4)) {
          call->Finish(&status, reinterpret_cast<void*>(5));
          step(5);
        }
      }
    }
  }
  cq.Shutdown();
  void* tag;
  bool ok;
  while (cq.Next(&tag, &ok)) {
  }
  return status;
}

TEST(MetricsServerTest, CountsByCodeAreExactlyTheCallsSent) {
  TestServer s(MetricsOptions());
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  v1::Vehicle vehicle;
  for (int i = 0; i < 2; ++i) ASSERT_TRUE(s.Get("uav1", &vehicle).ok());
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(s.Get("nobody", &vehicle).error_code(), grpc::NOT_FOUND);
  }
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(s.Get("bad/id", &vehicle).error_code(), grpc::INVALID_ARGUMENT);
  }
  v1::UpdateMapRequest no_sensor;
  no_sensor.set_vehicle_id("uav1");
  EXPECT_EQ(s.UpdateMap(no_sensor).error_code(), grpc::INVALID_ARGUMENT);
  ASSERT_TRUE(s.UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());
  for (int i = 0; i < 4; ++i) ASSERT_TRUE(HealthCheck(s, "").ok());
  EXPECT_EQ(HealthCheck(s, "no.such.Service").error_code(), grpc::NOT_FOUND);
  ASSERT_TRUE(ReflectionListServices(s).ok());
  EXPECT_EQ(
      GenericUnary(s, "/blindspot.v1.PlannerService/NoSuchRpc").error_code(),
      grpc::UNIMPLEMENTED);
  std::string bt;
  ASSERT_TRUE(s.ExportMap("uav1", &bt).ok());
  EXPECT_EQ(s.ExportMap("nobody", &bt).error_code(), grpc::NOT_FOUND);

  const v1::ServerStats stats = GetStats(s, /*include_vehicles=*/false);
  using Codes_ = std::map<std::string, uint64_t>;
  EXPECT_EQ(Codes(stats, "CreateVehicle"), (Codes_{{"OK", 1}}));
  EXPECT_EQ(Codes(stats, "GetVehicle"),
            (Codes_{{"OK", 2}, {"NOT_FOUND", 3}, {"INVALID_ARGUMENT", 2}}));
  EXPECT_EQ(Codes(stats, "UpdateMap"),
            (Codes_{{"OK", 1}, {"INVALID_ARGUMENT", 1}}));
  EXPECT_EQ(Codes(stats, "ExportMap"), (Codes_{{"OK", 1}, {"NOT_FOUND", 1}}));
  EXPECT_EQ(Codes(stats, "grpc.health.v1.Health/Check"),
            (Codes_{{"OK", 4}, {"NOT_FOUND", 1}}));
  EXPECT_EQ(
      Codes(stats,
            "grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"),
      (Codes_{{"OK", 1}}));
  EXPECT_EQ(Codes(stats, kUnknownRpc), (Codes_{{"UNIMPLEMENTED", 1}}));
  // Not called: listed, at zero. This call is counted once it has sent
  // its status, so not in its own answer.
  EXPECT_EQ(Codes(stats, "Step"), Codes_{});
  EXPECT_EQ(Codes(stats, "GetServerStats"), Codes_{});

  // Histograms agree with the codes; rpcs are sorted.
  std::vector<std::string> names;
  for (const v1::RpcStats& r : stats.rpcs()) {
    names.push_back(r.rpc());
    uint64_t by_code = 0;
    for (const auto& [code, n] : r.calls_by_code()) by_code += n;
    uint64_t by_bucket = 0;
    for (uint64_t n : r.latency().counts()) by_bucket += n;
    EXPECT_EQ(r.latency().counts_size(), kLatencyBuckets) << r.rpc();
    EXPECT_EQ(r.latency().upper_bounds_ms_size(), kLatencyBuckets - 1);
    EXPECT_EQ(r.latency().count(), by_code) << r.rpc();
    EXPECT_EQ(by_bucket, by_code) << r.rpc();
    EXPECT_EQ(r.latency().sum_ms() > 0.0, by_code > 0) << r.rpc();
  }
  EXPECT_TRUE(std::is_sorted(names.begin(), names.end()));
  EXPECT_EQ(names.size(), 13u + 3u + 1u);  // served + unknown

  const v1::ServerStats later = GetStats(s, false);
  EXPECT_EQ(Codes(later, "GetServerStats"), (Codes_{{"OK", 1}}));
}

TEST(MetricsServerTest, VehiclesMapsAndServerFigures) {
  TestServer s(MetricsOptions());
  ASSERT_TRUE(s.ok());
  for (const char* id : {"uav3", "uav1", "uav2"}) {
    ASSERT_TRUE(s.Create(id, WallWorldConfig()).ok());
  }
  v1::DeleteVehicleRequest del;
  del.set_vehicle_id("uav2");
  v1::DeleteVehicleResponse deleted;
  ASSERT_TRUE(
      s.Call(&v1::PlannerService::Stub::DeleteVehicle, del, &deleted).ok());
  v1::UpdateMapResponse update;
  ASSERT_TRUE(s.UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0), &update).ok());

  const v1::ServerStats brief = GetStats(s, /*include_vehicles=*/false);
  EXPECT_EQ(brief.live_vehicles(), 2);
  EXPECT_EQ(brief.vehicles_size(), 0);

  const v1::ServerStats stats = GetStats(s, /*include_vehicles=*/true);
  EXPECT_EQ(stats.replica_id(), "replica-7");
  EXPECT_EQ(stats.live_vehicles(), 2);
  ASSERT_EQ(stats.vehicles_size(), 2);
  const v1::VehicleStats& uav1 = stats.vehicles(0);
  const v1::VehicleStats& uav3 = stats.vehicles(1);
  EXPECT_EQ(uav1.vehicle_id(), "uav1");
  EXPECT_EQ(uav3.vehicle_id(), "uav3");
  EXPECT_EQ(uav1.map_revision(), update.update().map_revision());
  EXPECT_GT(uav1.map_revision(), 0u);
  EXPECT_EQ(uav3.map_revision(), 0u);
  EXPECT_EQ(uav3.map_known_cells(), 0u);  // nothing seen yet
  // The leaves of the map as exported (ExportMap writes the window back
  // as GetServerStats does): the same octree.
  std::string bt;
  ASSERT_TRUE(s.ExportMap("uav1", &bt).ok());
  std::istringstream in(bt);
  octomap::OcTree tree(0.1);
  ASSERT_TRUE(tree.readBinary(in));
  EXPECT_GT(tree.getNumLeafNodes(), 1000u);
  EXPECT_EQ(uav1.map_known_cells(), tree.getNumLeafNodes());
  // The window alone is 120 x 120 x 40 cells of 8 bytes or more.
  EXPECT_GT(uav3.map_memory_bytes(), 120u * 120u * 40u * 8u);
  EXPECT_GT(uav1.map_memory_bytes(), uav3.map_memory_bytes());
  EXPECT_EQ(stats.workers(), 2);  // TestServer's
  EXPECT_EQ(stats.worker_queue_depth(), 0);
  EXPECT_GT(stats.resident_memory_bytes(), uint64_t{1} << 20);
  EXPECT_GT(stats.uptime_s(), 0.0);
}

TEST(MetricsServerTest, PrometheusTextHasTheCountsOfGetServerStats) {
  TestServer s(MetricsOptions());
  ASSERT_TRUE(s.ok());
  ASSERT_NE(s.server().metrics_port(), 0);
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  ASSERT_TRUE(s.UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());
  v1::Vehicle vehicle;
  EXPECT_EQ(s.Get("nobody", &vehicle).error_code(), grpc::NOT_FOUND);
  ASSERT_TRUE(HealthCheck(s, "").ok());
  GetStats(s, false);  // GetServerStats itself is counted too

  httplib::Client http("127.0.0.1", s.server().metrics_port());
  http.set_connection_timeout(5);
  http.set_read_timeout(10);
  httplib::Result scraped = http.Get("/metrics");
  ASSERT_TRUE(scraped) << httplib::to_string(scraped.error());
  EXPECT_EQ(scraped->status, 200);
  EXPECT_EQ(scraped->get_header_value("Content-Type"), kPrometheusContentType);
  // Nothing is called between the scrape and this answer (which does not
  // count itself), so every count is the same.
  const v1::ServerStats stats = GetStats(s, /*include_vehicles=*/true);

  Exposition e = Parse(scraped->body);
  ASSERT_THAT(e.errors, ElementsAre());
  for (const char* family :
       {"blindspot_rpc_latency_ms", "blindspot_rpc_calls_total",
        "blindspot_live_vehicles", "blindspot_vehicle_map_known_cells",
        "blindspot_vehicle_map_memory_bytes", "blindspot_worker_queue_depth",
        "blindspot_workers", "blindspot_resident_memory_bytes",
        "blindspot_uptime_seconds"}) {
    EXPECT_EQ(e.help.count(family), 1u) << family;
    EXPECT_EQ(e.type.count(family), 1u) << family;
  }
  size_t call_samples = 0;
  for (const v1::RpcStats& rpc : stats.rpcs()) {
    const std::string& name = rpc.rpc();
    for (const auto& [code, n] : rpc.calls_by_code()) {
      EXPECT_EQ(
          e.Value("blindspot_rpc_calls_total", {{"rpc", name}, {"code", code}}),
          static_cast<double>(n))
          << name << " " << code;
      ++call_samples;
    }
    const v1::LatencyHistogram& h = rpc.latency();
    uint64_t cumulative = 0;
    for (int i = 0; i < h.counts_size(); ++i) {
      cumulative += h.counts(i);
      const std::string le = i < h.upper_bounds_ms_size()
                                 ? FormatPrometheusDouble(h.upper_bounds_ms(i))
                                 : "+Inf";
      EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_bucket",
                        {{"rpc", name}, {"le", le}}),
                static_cast<double>(cumulative))
          << name << " le=" << le;
    }
    EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_count", {{"rpc", name}}),
              static_cast<double>(h.count()))
        << name;
    EXPECT_EQ(e.Value("blindspot_rpc_latency_ms_sum", {{"rpc", name}}),
              h.sum_ms())
        << name;
  }
  EXPECT_EQ(e.All("blindspot_rpc_calls_total").size(), call_samples);
  EXPECT_EQ(e.All("blindspot_rpc_latency_ms_count").size(),
            static_cast<size_t>(stats.rpcs_size()));
  EXPECT_EQ(e.Value("blindspot_rpc_calls_total",
                    {{"rpc", "GetServerStats"}, {"code", "OK"}}),
            1);
  EXPECT_EQ(e.Value("blindspot_rpc_calls_total",
                    {{"rpc", "GetVehicle"}, {"code", "NOT_FOUND"}}),
            1);
  // The le bounds parse back to the documented ones.
  std::vector<double> les;
  for (const Sample* sample : e.All("blindspot_rpc_latency_ms_bucket")) {
    if (sample->labels.at("rpc") == "Step") {
      les.push_back(std::strtod(sample->labels.at("le").c_str(), nullptr));
    }
  }
  ASSERT_EQ(les.size(), 18u);
  for (size_t i = 0; i < kLatencyBucketBoundsMs.size(); ++i) {
    EXPECT_EQ(les[i], kLatencyBucketBoundsMs[i]);
  }
  EXPECT_TRUE(std::isinf(les.back()));

  EXPECT_EQ(e.Value("blindspot_live_vehicles"), stats.live_vehicles());
  EXPECT_EQ(e.Value("blindspot_workers"), stats.workers());
  ASSERT_EQ(stats.vehicles_size(), 1);
  EXPECT_EQ(e.Value("blindspot_vehicle_map_known_cells", {{"vehicle", "uav1"}}),
            static_cast<double>(stats.vehicles(0).map_known_cells()));
  EXPECT_EQ(
      e.Value("blindspot_vehicle_map_memory_bytes", {{"vehicle", "uav1"}}),
      static_cast<double>(stats.vehicles(0).map_memory_bytes()));
  EXPECT_GT(e.Value("blindspot_resident_memory_bytes"), 0);
  EXPECT_GT(e.Value("blindspot_uptime_seconds"), 0);
  EXPECT_EQ(e.Value("blindspot_replica_info", {{"replica", "replica-7"}}), 1);
  EXPECT_THAT(e.errors, ElementsAre());

  httplib::Result health = http.Get("/healthz");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->status, 200);
  EXPECT_EQ(health->body, "ok");
  httplib::Result missing = http.Get("/nothing-here");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);

  const int port = s.server().metrics_port();
  s.Stop();  // stops the HTTP server first
  httplib::Client after("127.0.0.1", port);
  after.set_connection_timeout(2);
  EXPECT_FALSE(after.Get("/healthz"));
}

std::string HeaderOf(const grpc::ClientContext& ctx) {
  const auto& metadata = ctx.GetServerInitialMetadata();
  auto [begin, end] = metadata.equal_range(kReplicaHeader);
  if (begin == end) return "<none>";
  std::string value(begin->second.data(), begin->second.size());
  if (std::next(begin) != end) value += " <and more>";
  return value;
}

TEST(MetricsServerTest, EveryResponseNamesTheReplica) {
  TestServer s(MetricsOptions("replica-7"));
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s.server().replica_id(), "replica-7");
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  ASSERT_TRUE(s.UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0)).ok());

  {  // unary, OK
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "");
    v1::GetVehicleRequest request;
    request.set_vehicle_id("uav1");
    v1::Vehicle response;
    ASSERT_TRUE(s.stub().GetVehicle(&ctx, request, &response).ok());
    EXPECT_EQ(HeaderOf(ctx), "replica-7");
  }
  {  // unary, failed
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "");
    v1::GetVehicleRequest request;
    request.set_vehicle_id("nobody");
    v1::Vehicle response;
    EXPECT_EQ(s.stub().GetVehicle(&ctx, request, &response).error_code(),
              grpc::NOT_FOUND);
    EXPECT_EQ(HeaderOf(ctx), "replica-7");
  }
  std::string bt;
  {  // server streaming
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "");
    v1::ExportMapRequest request;
    request.set_vehicle_id("uav1");
    request.set_chunk_bytes(256);
    auto reader = s.stub().ExportMap(&ctx, request);
    v1::MapChunk chunk;
    int chunks = 0;
    while (reader->Read(&chunk)) {
      bt += chunk.data();
      ++chunks;
    }
    ASSERT_TRUE(reader->Finish().ok());
    EXPECT_GT(chunks, 1);
    EXPECT_EQ(HeaderOf(ctx), "replica-7");
  }
  {  // client streaming
    grpc::ClientContext ctx;
    testing::Prepare(&ctx, "");
    v1::ImportMapResponse response;
    auto writer = s.stub().ImportMap(&ctx, &response);
    v1::ImportMapRequest message;
    message.set_vehicle_id("uav1");
    message.set_data(bt);
    ASSERT_TRUE(writer->Write(message));
    writer->WritesDone();
    ASSERT_TRUE(writer->Finish().ok());
    EXPECT_EQ(HeaderOf(ctx), "replica-7");
  }
  std::string health_header;
  ASSERT_TRUE(HealthCheck(s, "", &health_header).ok());
  EXPECT_EQ(health_header, "replica-7");
  EXPECT_EQ(HealthCheck(s, "no.such.Service", &health_header).error_code(),
            grpc::NOT_FOUND);
  EXPECT_EQ(health_header, "replica-7");
}

TEST(MetricsServerTest, DefaultReplicaIdIsHostnameAndPort) {
  TestServer s(MetricsOptions(/*replica_id=*/""));
  ASSERT_TRUE(s.ok());
  char host[256] = {};
  ASSERT_EQ(gethostname(host, sizeof(host) - 1), 0);
  const std::string expected = absl::StrCat(host, ":", s.server().port());
  EXPECT_EQ(s.server().replica_id(), expected);
  std::string header;
  ASSERT_TRUE(HealthCheck(s, "", &header).ok());
  EXPECT_EQ(header, expected);
  EXPECT_EQ(GetStats(s, false).replica_id(), expected);
}

TEST(MetricsServerTest, MetricsOffByDefault) {
  TestServer s;
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s.server().metrics_port(), 0);
}

// A socket listening on 127.0.0.1 with SO_REUSEPORT (as cpp-httplib's
// default options would set); its port, or -1.
int ListenWithReusePort(int* fd_out) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  int yes = 1;
  setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  setsockopt(fd, SOL_SOCKET, SO_REUSEPORT, &yes, sizeof(yes));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t len = sizeof(addr);
  if (bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 ||
      listen(fd, 4) != 0 ||
      getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) != 0) {
    close(fd);
    return -1;
  }
  *fd_out = fd;
  return ntohs(addr.sin_port);
}

TEST(MetricsServerTest, MetricsPortInUseFailsNamingTheOption) {
  TestServer first(MetricsOptions());
  ASSERT_TRUE(first.ok());
  ServerOptions options = MetricsOptions();
  options.listen_address = "127.0.0.1:0";
  options.workers = 1;
  options.metrics_listen =
      absl::StrCat("127.0.0.1:", first.server().metrics_port());
  auto second = PlannerServer::BuildAndStart(options);
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(second.status().message(), HasSubstr("metrics_listen"));

  // Also when the holder allows port sharing: ours does not.
  int fd = -1;
  const int port = ListenWithReusePort(&fd);
  ASSERT_GT(port, 0);
  options.metrics_listen = absl::StrCat("127.0.0.1:", port);
  auto third = PlannerServer::BuildAndStart(options);
  close(fd);
  ASSERT_FALSE(third.ok());
  EXPECT_THAT(third.status().message(), HasSubstr("metrics_listen"));
}

TEST(MetricsServerTest, OptionsAreCheckedNamingThem) {
  struct Case {
    const char* field;
    void (*spoil)(ServerOptions*);
  };
  const Case cases[] = {
      {"metrics_listen", [](ServerOptions* o) { o->metrics_listen = "x"; }},
      {"metrics_listen", [](ServerOptions* o) { o->metrics_listen = ":9464"; }},
      {"metrics_listen",
       [](ServerOptions* o) { o->metrics_listen = "127.0.0.1:70000"; }},
      {"metrics_listen",
       [](ServerOptions* o) {
         o->listen_address = "127.0.0.1:50999";
         o->metrics_listen = "127.0.0.1:50999";
       }},
      {"replica_id", [](ServerOptions* o) { o->replica_id = "a\nb"; }},
      {"replica_id",
       [](ServerOptions* o) { o->replica_id = std::string(257, 'r'); }},
  };
  for (const Case& c : cases) {
    ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    c.spoil(&options);
    const absl::Status status = ValidateServerOptions(options);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(status.message(), HasSubstr(c.field));
  }
  ServerOptions fine;
  fine.metrics_listen = "[::1]:0";
  fine.replica_id = std::string(256, 'r');
  EXPECT_TRUE(ValidateServerOptions(fine).ok());
}

// Each planning response names its stages once each: the request and
// response conversion as "convert", then the core stages.
TEST(MetricsServerTest, PlanningResponsesNameTheirStages) {
  TestServer s(MetricsOptions());
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s.Create("uav1", WallWorldConfig()).ok());
  // The stages are parts of the call's compute time: together no longer.
  auto names = [](const v1::ComputeTiming& timing) {
    std::vector<std::string> out;
    double staged_ms = 0.0;
    for (const v1::StageTime& stage : timing.stages()) {
      out.push_back(stage.stage());
      staged_ms += stage.compute_ms();
    }
    EXPECT_LE(staged_ms, timing.compute_ms() + 1e-9);
    return out;
  };
  v1::UpdateMapResponse update;
  ASSERT_TRUE(s.UpdateMap(WallUpdate("uav1", 3.0, kStart, 0.0), &update).ok());
  EXPECT_THAT(names(update.timing()), ElementsAre("convert", "update_map"));
  v1::PlanInitialResponse plan;
  ASSERT_TRUE(
      s.Plan(testing::PlanRequest("uav1", kStart, 0.0, testing::Vec(8, 0, 1)),
             &plan)
          .ok());
  EXPECT_THAT(names(plan.timing()), ElementsAre("convert", "plan"));

  v1::ClassifyOcclusionRequest classify;
  classify.set_vehicle_id("uav1");
  *classify.mutable_state() = testing::State(kStart, 0.1);
  v1::ClassifyOcclusionResponse classified;
  ASSERT_TRUE(s.Call(&v1::PlannerService::Stub::ClassifyOcclusion, classify,
                     &classified)
                  .ok());
  EXPECT_THAT(names(classified.timing()), ElementsAre("convert", "classify"));

  v1::GetBestCandidateRequest best;
  best.set_vehicle_id("uav1");
  *best.mutable_state() = testing::State(kStart, 0.2);
  v1::GetBestCandidateResponse decided;
  ASSERT_TRUE(
      s.Call(&v1::PlannerService::Stub::GetBestCandidate, best, &decided).ok());
  EXPECT_THAT(names(decided.timing()), ElementsAre("convert", "decide"));

  v1::StepRequest step;
  step.set_vehicle_id("uav1");
  *step.mutable_state() = testing::State(kStart, 0.3);
  *step.mutable_point_cloud() = testing::WallCloud(3.0, kStart);
  v1::StepResponse stepped;
  ASSERT_TRUE(s.Step(step, &stepped).ok());
  EXPECT_THAT(names(stepped.timing()),
              ElementsAre("convert", "update_map", "step"));
  v1::StepRequest bare = step;
  bare.clear_point_cloud();
  bare.mutable_state()->set_stamp_s(0.4);
  ASSERT_TRUE(s.Step(bare, &stepped).ok());
  EXPECT_THAT(names(stepped.timing()), ElementsAre("convert", "step"));
}

}  // namespace
}  // namespace blindspot::server
