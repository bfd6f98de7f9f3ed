#include "server/metrics_http.h"

#include <httplib.h>
#include <sys/socket.h>

#include <chrono>
#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace blindspot::server {
namespace {

constexpr int kServingThreads = 2;
constexpr time_t kConnectionTimeoutS = 2;

struct HostPort {
  std::string host;
  int port = -1;
};

// "host:port" with a non-empty host ("[v6]" loses its brackets).
absl::StatusOr<HostPort> ParseHostPort(const std::string& address) {
  const size_t colon = address.rfind(':');
  HostPort out;
  if (colon == std::string::npos || colon == 0 ||
      !absl::SimpleAtoi(address.substr(colon + 1), &out.port) || out.port < 0 ||
      out.port > 65535) {
    return absl::InvalidArgumentError(absl::StrCat(
        "metrics_listen '", address,
        "' must be host:port with a port in [0, 65535] (0: any free port), "
        "e.g. 127.0.0.1:9464"));
  }
  out.host = address.substr(0, colon);
  if (out.host.size() >= 2 && out.host.front() == '[' &&
      out.host.back() == ']') {
    out.host = out.host.substr(1, out.host.size() - 2);
  }
  return out;
}

// httplib's default sets SO_REUSEPORT, which would let a second process
// share the port (and answer half the scrapes): SO_REUSEADDR only.
void ExclusiveSocketOptions(socket_t sock) {
  int yes = 1;
  setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
}

}  // namespace

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& listen_address, RenderFn render) {
  absl::StatusOr<HostPort> address = ParseHostPort(listen_address);
  if (!address.ok()) return address.status();

  auto http = std::make_unique<httplib::Server>();
  http->new_task_queue = [] {
    return new httplib::ThreadPool(kServingThreads);
  };
  http->set_socket_options(ExclusiveSocketOptions);
  http->set_keep_alive_max_count(1);
  http->set_keep_alive_timeout(kConnectionTimeoutS);
  http->set_read_timeout(kConnectionTimeoutS, 0);
  http->set_write_timeout(kConnectionTimeoutS, 0);
  http->Get("/metrics", [render = std::move(render)](const httplib::Request&,
                                                     httplib::Response& res) {
    res.set_content(render(), kPrometheusContentType);
  });
  http->Get("/healthz", [](const httplib::Request&, httplib::Response& res) {
    res.set_content("ok", "text/plain");
  });

  int port = address->port;
  bool bound = false;
  if (port == 0) {
    port = http->bind_to_any_port(address->host);
    bound = port > 0;
  } else {
    bound = http->bind_to_port(address->host, port);
  }
  if (!bound) {
    return absl::UnavailableError(
        absl::StrCat("metrics_listen '", listen_address,
                     "': cannot listen there (port in use or not a local "
                     "address)"));
  }
  std::unique_ptr<MetricsHttpServer> server(
      new MetricsHttpServer(std::move(http), port));
  MetricsHttpServer* raw = server.get();
  server->listener_ = std::thread([raw] {
    raw->http_->listen_after_bind();
    raw->listen_returned_.store(true);
  });
  // stop() only acts once the accept loop runs: wait for it (it starts at
  // once; the socket already queues connections meanwhile).
  while (!raw->http_->is_running() && !raw->listen_returned_.load()) {
    std::this_thread::sleep_for(std::chrono::microseconds(100));
  }
  return server;
}

MetricsHttpServer::MetricsHttpServer(std::unique_ptr<httplib::Server> http,
                                     int port)
    : http_(std::move(http)), port_(port) {}

MetricsHttpServer::~MetricsHttpServer() { Stop(); }

void MetricsHttpServer::Stop() {
  absl::MutexLock lock(&mu_);
  if (stopped_) return;
  stopped_ = true;
  http_->stop();
  if (listener_.joinable()) listener_.join();
}

}  // namespace blindspot::server
