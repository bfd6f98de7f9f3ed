// MetricsHttpServer: the server's figures over plain HTTP for Prometheus,
// on Debian's cpp-httplib (libcpp-httplib-dev), on a port of its own
// (ServerOptions::metrics_listen):
//   GET /metrics  200, Content-Type "text/plain; version=0.0.4", the text
//                 the render function returns (RenderPrometheusText of the
//                 server's ServerStats, metrics.h)
//   GET /healthz  200 "ok" (the process serves HTTP; gRPC health is
//                 grpc.health.v1 on the main port)
//   anything else 404.
//
// Usage:
//   absl::StatusOr<std::unique_ptr<MetricsHttpServer>> http =
//       MetricsHttpServer::Start("127.0.0.1:0", [] { return Render(); });
//   int port = (*http)->port();
//   (*http)->Stop();  // before the objects the render function uses go
//
// It binds to the given address only (SO_REUSEADDR, never SO_REUSEPORT, so
// a port another process listens on fails Start). Two threads serve; each
// connection carries one request and idle or slow connections are dropped
// after 2 s, so Stop() waits at most that long for requests in flight.
//
// Thread safety: thread-safe; `render` is called on the server's threads,
// possibly two at a time.
#ifndef BLINDSPOT_SERVER_METRICS_HTTP_H_
#define BLINDSPOT_SERVER_METRICS_HTTP_H_

#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"

namespace httplib {
class Server;
}  // namespace httplib

namespace blindspot::server {

// The Content-Type of GET /metrics.
inline constexpr char kPrometheusContentType[] = "text/plain; version=0.0.4";

class MetricsHttpServer {
 public:
  using RenderFn = std::function<std::string()>;

  // Listens on `listen_address` ("host:port", IPv6 hosts in brackets; port
  // 0 picks a free one) and serves until Stop(). UNAVAILABLE naming
  // metrics_listen when it cannot bind there (port in use, not a local
  // address); INVALID_ARGUMENT when the address is not host:port.
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(
      const std::string& listen_address, RenderFn render);
  ~MetricsHttpServer();  // Stop()
  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  int port() const { return port_; }

  // Closes the listening socket, waits for requests in flight, joins the
  // threads. Idempotent.
  void Stop();

 private:
  MetricsHttpServer(std::unique_ptr<httplib::Server> http, int port);

  const std::unique_ptr<httplib::Server> http_;
  const int port_;
  std::thread listener_;
  std::atomic<bool> listen_returned_{false};
  absl::Mutex mu_;
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace blindspot::server

#endif  // BLINDSPOT_SERVER_METRICS_HTTP_H_
