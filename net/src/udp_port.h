// One UDP socket (standalone Asio) with receive timeouts, for the sender and
// the receiver, which both run on their caller's thread.
#ifndef KNOTCAST_NET_UDP_PORT_H_
#define KNOTCAST_NET_UDP_PORT_H_

#include <asio.hpp>
#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "knotcast/status.h"

namespace knotcast::net {

using Clock = std::chrono::steady_clock;
inline uint64_t NowMicros() {
  return uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(Clock::now().time_since_epoch()).count());
}

class UdpPort {
 public:
  // Bound to `port` on all local addresses (0: any free port), or with
  // `peer` set, to an ephemeral port of the family of `peer`.
  static Result<std::unique_ptr<UdpPort>> Open(int port, const asio::ip::udp::endpoint* peer = nullptr);
  static Result<asio::ip::udp::endpoint> Resolve(const std::string& host, int port);

  int local_port() const { return local_port_; }
  Status SendTo(const asio::ip::udp::endpoint& to, const std::vector<uint8_t>& bytes);
  struct Datagram {
    std::vector<uint8_t> bytes;
    asio::ip::udp::endpoint from;
  };
  // The next datagram, or nothing after `timeout`.
  std::optional<Datagram> Receive(Clock::duration timeout);
  // A datagram that has already arrived, or nothing at once.
  std::optional<Datagram> TryReceive();

 private:
  UdpPort() : socket_(io_) {}
  asio::io_context io_;
  asio::ip::udp::socket socket_;
  int local_port_ = 0;
  std::vector<uint8_t> buffer_ = std::vector<uint8_t>(65536);
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_UDP_PORT_H_
