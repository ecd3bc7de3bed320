// The .kc file: "KNCT", a varint-length StreamHeader, then one record per
// frame. Up to bitstream version 2 a record is a varint-length packet. From
// version 3 it starts with varint(length << 2 | kind): kind 0 a packet of
// `length` bytes; 1 and 2 the payload of a knot packet or knot refresh
// without the protobuf wrapper (the reader puts it back, byte for byte); 3 a
// run of `length` empty records (in-between frames), no bytes following.
// Readers check every length against the limits in stream.h and the bytes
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
class RecordFraming {
 public:
  explicit RecordFraming(uint32_t version = kBitstreamVersion) : version_(version) {}
  size_t Add(const std::vector<uint8_t>& packet);

 private:
  uint32_t version_;
  uint32_t run_ = 0;  // empty records since the last packet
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
  std::vector<uint8_t> body_;
  uint32_t packets_ = 0;
  uint32_t run_ = 0;  // version 3: empty records not yet written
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
