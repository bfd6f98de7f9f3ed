// Which servers the load generator may load: its own machine and the
// project's test hosts on private networks, never a public address (a load
// generator pointed at someone else's server is an attack).
//
// Accepted targets are HOST:PORT with PORT in 1..65535 and HOST one of
//   - "localhost";
//   - an IPv4 literal in 127.0.0.0/8 (loopback) or an RFC 1918 private
//     range: 10.0.0.0/8, 172.16.0.0/12, 192.168.0.0/16;
//   - a bracketed IPv6 literal, "[::1]:PORT" (loopback) or a unique local
//     address in fc00::/7 (RFC 4193), or an IPv4-mapped ::ffff:a.b.c.d of
//     an accepted IPv4 address;
//   - a host name whose every resolved address (getaddrinfo) is one of the
//     above, e.g. a test host on the lab network.
// There is no override: anything else is refused with InvalidArgument
// naming the address that is not private.
//
// Usage:
//   absl::Status s = CheckLoadTarget("127.0.0.1:50051");  // OK
//   CheckLoadTarget("8.8.8.8:443");  // InvalidArgument
//
// Thread safety: thread-safe (host names are resolved with getaddrinfo).
#ifndef BLINDSPOT_CLIENT_LOAD_TARGET_H_
#define BLINDSPOT_CLIENT_LOAD_TARGET_H_

#include <string>

#include "absl/status/status.h"

namespace blindspot::load {

// OK when `target` may be loaded (see the file comment).
absl::Status CheckLoadTarget(const std::string& target);

// Whether a numeric address (no brackets, no port) is loopback or private
// as above. False for anything that is not an IPv4 or IPv6 literal.
bool IsLoopbackOrPrivateAddress(const std::string& address);

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_TARGET_H_
