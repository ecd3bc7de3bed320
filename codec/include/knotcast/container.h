// The .kc file: "KNCT", a varint-length StreamHeader, then one record per
// frame. Up to bitstream version 2 a record is a varint-length packet. From
// version 3 it starts with varint(length << 2 | kind): kind 0 a packet of
// `length` bytes; 1 and 2 the payload of a knot packet or knot refresh
// without the protobuf wrapper (the reader puts it back, byte for byte); 3 a
// run of `length` empty records (in-between frames), no bytes following.
// From version 6 a record of kind 1 or 2 also stands for the empty records
// of its span (the frames it spans less one, as the packet says): the
// in-between frames cost nothing. A knot packet not followed by all of them
// is written as kind 0. Readers check every length against the limits in stream.h and the bytes
// actually present.
#ifndef KNOTCAST_CONTAINER_H_
#define KNOTCAST_CONTAINER_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "knotcast/status.h"
#include "knotcast/stream.h"

namespace knotcast {

// Bytes a varint-length record of `size` bytes takes (the stream header, and
// every packet before version 3).
size_t FramedPacketSize(size_t size);

// Bytes the file grows by for each record appended in order, framing
// included: what ContainerWriter writes, for callers that count as they go
// (rate control, statistics).
// A knot packet is charged as if its span's empty records follow; if they do
// not, the record that breaks the span is charged the difference (a span the
// stream ends inside costs 3 bytes more than counted: the encoder never ends
// one so).
class RecordFraming {
 public:
  explicit RecordFraming(uint32_t version = kBitstreamVersion, uint32_t packet_interval = 0)
      : version_(version), packet_interval_(packet_interval) {}
  explicit RecordFraming(const StreamInfo& stream) : RecordFraming(stream.version, stream.packet_interval) {}
  size_t Add(const std::vector<uint8_t>& packet);

 private:
  uint32_t version_;
  uint32_t packet_interval_;
  uint32_t run_ = 0;           // empty records since the last packet
  uint32_t implied_left_ = 0;  // version 6: empty records the last knot packet stands for, not yet seen
  uint32_t implied_seen_ = 0;  // and those seen
  size_t unbundled_extra_ = 0; // what that packet costs more as kind 0
};

// Collects the packets in memory and writes the whole file on Finish(), to a
// temporary name renamed into place, so no half-written file is ever left.
class ContainerWriter {
 public:
  static Result<std::unique_ptr<ContainerWriter>> Create(const std::string& path, const StreamInfo& stream);
  ~ContainerWriter();
  Status Append(const std::vector<uint8_t>& packet);
  // Writes the file with frame_count = packets appended.
  Status Finish();
  // Bytes the file has so far (header included), as it would be written now.
  uint64_t bytes() const;

 private:
  ContainerWriter() = default;
  std::string path_;
  StreamInfo stream_;
  void FlushRun();
  // Writes the held knot packet: as kind 1 or 2 when its span's empty
  // records all came (`whole`), else as kind 0 followed by those that did.
  void FlushHeld(bool whole);
  void WriteRecord(uint32_t kind, const uint8_t* data, size_t size);
  std::vector<uint8_t> body_;
  uint32_t packets_ = 0;
  uint32_t run_ = 0;  // version 3: empty records not yet written
  // Version 6: a knot packet waiting for the empty records of its span, its
  // record kind and where its stored bytes start.
  std::vector<uint8_t> held_;
  uint32_t held_kind_ = 0;
  size_t held_payload_ = 0;
  uint32_t held_span_ = 0;
  uint32_t held_empties_ = 0;
};

class ContainerReader {
 public:
  static Result<std::unique_ptr<ContainerReader>> Open(const std::string& path);
  // The same from a whole file's bytes in memory; `name` is what errors call it.
  static Result<std::unique_ptr<ContainerReader>> FromBytes(std::vector<uint8_t> bytes, const std::string& name = "stream");
  const StreamInfo& stream() const { return stream_; }
  // The next packet; false at the clean end of the file.
  Result<bool> Next(std::vector<uint8_t>* packet);
  uint64_t file_bytes() const { return data_.size(); }

 private:
  ContainerReader() = default;
  StreamInfo stream_;
  std::vector<uint8_t> data_;
  size_t pos_ = 0;
  uint32_t packets_read_ = 0;
  uint32_t run_left_ = 0;  // empty records still to return from a run
};

// Serialised StreamHeader of `stream`, and its parse with every field checked.
std::vector<uint8_t> EncodeStreamHeader(const StreamInfo& stream);
Result<StreamInfo> DecodeStreamHeader(const uint8_t* data, size_t size);
Status ValidateStreamInfo(const StreamInfo& stream);

}  // namespace knotcast

#endif  // KNOTCAST_CONTAINER_H_
