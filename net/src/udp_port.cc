#include "udp_port.h"

namespace knotcast::net {

Result<std::unique_ptr<UdpPort>> UdpPort::Open(int port, const asio::ip::udp::endpoint* peer) {
  if (port < 0 || port > 65535) return InvalidArgument("port out of range");
  std::unique_ptr<UdpPort> p(new UdpPort());
  asio::error_code ec;
  const asio::ip::udp protocol = peer ? peer->protocol() : asio::ip::udp::v4();
  p->socket_.open(protocol, ec);
  if (!ec) p->socket_.bind(asio::ip::udp::endpoint(protocol, static_cast<uint16_t>(port)), ec);
  if (ec) return IoError("cannot open UDP port " + std::to_string(port) + ": " + ec.message());
  p->local_port_ = p->socket_.local_endpoint(ec).port();
  return p;
}

Result<asio::ip::udp::endpoint> UdpPort::Resolve(const std::string& host, int port) {
  if (port < 1 || port > 65535) return InvalidArgument("port out of range: " + std::to_string(port));
  asio::error_code ec;
  const asio::ip::address address = asio::ip::make_address(host, ec);
  if (ec) return InvalidArgument("not an IP address: " + host);
  return asio::ip::udp::endpoint(address, static_cast<uint16_t>(port));
}

Status UdpPort::SendTo(const asio::ip::udp::endpoint& to, const std::vector<uint8_t>& bytes) {
  asio::error_code ec;
  socket_.send_to(asio::buffer(bytes), to, 0, ec);
  // A receiver not yet (or no longer) listening makes the next send fail
  // with "connection refused" on some systems: that is loss, not an error.
  if (ec && ec != asio::error::connection_refused) return IoError("UDP send failed: " + ec.message());
  return Status::Ok();
}

std::optional<UdpPort::Datagram> UdpPort::Receive(Clock::duration timeout) {
  std::optional<Datagram> out;
  asio::ip::udp::endpoint from;
  bool done = false;
  socket_.async_receive_from(asio::buffer(buffer_), from, [&](const asio::error_code& ec, size_t n) {
    done = true;
    if (!ec) out = Datagram{std::vector<uint8_t>(buffer_.begin(), buffer_.begin() + long(n)), from};
  });
  io_.restart();
  io_.run_one_for(std::max(timeout, Clock::duration::zero()));
  if (!done) {
    socket_.cancel();
    io_.restart();
    io_.run();  // the cancelled handler
  }
  return out;
}

std::optional<UdpPort::Datagram> UdpPort::TryReceive() {
  asio::error_code ec;
  socket_.non_blocking(true, ec);
  if (ec) return std::nullopt;
  asio::ip::udp::endpoint from;
  const size_t n = socket_.receive_from(asio::buffer(buffer_), from, 0, ec);
  asio::error_code ignored;
  socket_.non_blocking(false, ignored);
  if (ec) return std::nullopt;  // would block: nothing there (or an error, as good as nothing)
  return Datagram{std::vector<uint8_t>(buffer_.begin(), buffer_.begin() + long(n)), from};
}

}  // namespace knotcast::net
