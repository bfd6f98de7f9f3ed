#include "client/load/target.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <cstdint>
#include <cstring>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace blindspot::load {
namespace {

bool PrivateV4(uint32_t a) {             // host byte order
  return (a >> 24) == 127 ||             // 127.0.0.0/8
         (a >> 24) == 10 ||              // 10.0.0.0/8
         (a >> 20) == (0xAC10u >> 4) ||  // 172.16.0.0/12
         (a >> 16) == 0xC0A8u;           // 192.168.0.0/16
}

bool PrivateV6(const in6_addr& a) {
  static const uint8_t kLoopback[16] = {0, 0, 0, 0, 0, 0, 0, 0,
                                        0, 0, 0, 0, 0, 0, 0, 1};
  if (std::memcmp(a.s6_addr, kLoopback, 16) == 0) return true;
  if ((a.s6_addr[0] & 0xFE) == 0xFC) return true;  // fc00::/7
  static const uint8_t kMapped[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xFF, 0xFF};
  if (std::memcmp(a.s6_addr, kMapped, 12) == 0) {
    const uint32_t v4 = (uint32_t{a.s6_addr[12]} << 24) |
                        (uint32_t{a.s6_addr[13]} << 16) |
                        (uint32_t{a.s6_addr[14]} << 8) | a.s6_addr[15];
    return PrivateV4(v4);
  }
  return false;
}

absl::Status Refuse(const std::string& target, const std::string& why) {
  return absl::InvalidArgumentError(absl::StrCat(
      "--target=", target, ": ", why,
      "; the load generator only loads loopback (127.0.0.0/8, ::1, "
      "localhost) and private addresses (10/8, 172.16/12, 192.168/16, "
      "fc00::/7)"));
}

}  // namespace

bool IsLoopbackOrPrivateAddress(const std::string& address) {
  in_addr v4;
  if (inet_pton(AF_INET, address.c_str(), &v4) == 1) {
    return PrivateV4(ntohl(v4.s_addr));
  }
  in6_addr v6;
  if (inet_pton(AF_INET6, address.c_str(), &v6) == 1) return PrivateV6(v6);
  return false;
}

absl::Status CheckLoadTarget(const std::string& target) {
  std::string host, port;
  if (!target.empty() && target[0] == '[') {
    const size_t close = target.find(']');
    if (close == std::string::npos || close + 1 >= target.size() ||
        target[close + 1] != ':') {
      return Refuse(target, "expected [IPV6]:PORT");
    }
    host = target.substr(1, close - 1);
    port = target.substr(close + 2);
    in6_addr v6;
    if (inet_pton(AF_INET6, host.c_str(), &v6) != 1) {
      return Refuse(target,
                    absl::StrCat("'", host, "' is not an IPv6 address"));
    }
  } else {
    const size_t colon = target.rfind(':');
    if (colon == std::string::npos || colon == 0) {
      return Refuse(target, "expected HOST:PORT");
    }
    host = target.substr(0, colon);
    port = target.substr(colon + 1);
    if (host.find(':') != std::string::npos) {
      return Refuse(target, "an IPv6 address needs brackets: [ADDRESS]:PORT");
    }
  }
  int port_number = 0;
  if (!absl::SimpleAtoi(port, &port_number) || port_number < 1 ||
      port_number > 65535) {
    return Refuse(target, absl::StrCat("port '", port, "' is not in 1..65535"));
  }
  if (absl::AsciiStrToLower(host) == "localhost") return absl::OkStatus();
  in_addr v4;
  in6_addr v6;
  if (inet_pton(AF_INET, host.c_str(), &v4) == 1 ||
      inet_pton(AF_INET6, host.c_str(), &v6) == 1) {
    if (IsLoopbackOrPrivateAddress(host)) return absl::OkStatus();
    return Refuse(target, absl::StrCat(host,
                                       " is not a loopback or private "
                                       "address"));
  }
  // A host name: every address it resolves to must be private.
  addrinfo hints;
  std::memset(&hints, 0, sizeof(hints));
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  const int rc = getaddrinfo(host.c_str(), nullptr, &hints, &found);
  if (rc != 0) {
    return Refuse(target, absl::StrCat("cannot resolve '", host,
                                       "': ", gai_strerror(rc)));
  }
  int addresses = 0;
  std::string bad;
  for (addrinfo* ai = found; ai != nullptr; ai = ai->ai_next) {
    char text[INET6_ADDRSTRLEN] = {0};
    if (ai->ai_family == AF_INET) {
      const auto* sa = reinterpret_cast<const sockaddr_in*>(ai->ai_addr);
      inet_ntop(AF_INET, &sa->sin_addr, text, sizeof(text));
    } else if (ai->ai_family == AF_INET6) {
      const auto* sa = reinterpret_cast<const sockaddr_in6*>(ai->ai_addr);
      inet_ntop(AF_INET6, &sa->sin6_addr, text, sizeof(text));
    } else {
      continue;
    }
    ++addresses;
    if (!IsLoopbackOrPrivateAddress(text) && bad.empty()) bad = text;
  }
  freeaddrinfo(found);
  if (addresses == 0) {
    return Refuse(target, absl::StrCat("'", host, "' has no IP address"));
  }
  if (!bad.empty()) {
    return Refuse(target, absl::StrCat("'", host, "' resolves to ", bad,
                                       ", which is not a loopback or private "
                                       "address"));
  }
  return absl::OkStatus();
}

}  // namespace blindspot::load
