// The receiver's state machine fed datagrams directly, without waiting on
// its socket: what the datagram fuzzer drives. It is the same ReceiverImpl
// that Receiver::Create makes (reassembly, ordering, loss, the decoder,
// feedback, which still goes out of its socket on 127.0.0.1).
#ifndef KNOTCAST_NET_DATAGRAM_FEED_H_
#define KNOTCAST_NET_DATAGRAM_FEED_H_

#include <cstddef>
#include <cstdint>
#include <memory>

#include "knotcast/net.h"

namespace knotcast::net {

class DatagramFeed {
 public:
  virtual ~DatagramFeed() = default;
  static Result<std::unique_ptr<DatagramFeed>> Create(const ReceiverConfig& config);
  // Handles `bytes` as one datagram from 127.0.0.1:`from_port`, then hands
  // `sink` the frames that are due (with `flush`, every frame known of, the
  // rest of a stream of known length concealed: what the end of a stream does).
  virtual Status Feed(const uint8_t* bytes, size_t size, uint16_t from_port, const Receiver::FrameSink& sink, bool flush) = 0;
  virtual const ReceiverStats& stats() const = 0;
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_DATAGRAM_FEED_H_
