// Authenticated encryption of datagrams under a pre-shared 32-byte key
// (libsodium's ChaCha20-Poly1305, IETF). Each side of a stream seals what it
// sends in its own direction (0: media, 1: feedback) under a session key
// derived from the key and a random 8-byte session salt (BLAKE2b), with its
// packet counter as the nonce, so that no nonce is used twice under a key
// however many sessions share it. The header is the associated data:
//
//   'K' | version 1 | direction | salt (8) | counter (8, little-endian) | ciphertext | tag (16)
//
// Open() takes only the opposite direction, from the first session that
// opens (a later salt is another sender or an old capture), and each counter
// once: a window of the last kReplayWindow counters, older ones refused.
#ifndef KNOTCAST_NET_DATAGRAM_SEAL_H_
#define KNOTCAST_NET_DATAGRAM_SEAL_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

#include "knotcast/status.h"

namespace knotcast::net {

constexpr size_t kSealKeyBytes = 32;
constexpr size_t kSealHeaderBytes = 19;
constexpr size_t kSealTagBytes = 16;
constexpr size_t kSealOverhead = kSealHeaderBytes + kSealTagBytes;
constexpr uint64_t kReplayWindow = 1024;

class DatagramSeal {
 public:
  // `key` must be kSealKeyBytes; `send_direction` 0 or 1.
  static Result<DatagramSeal> Create(const std::vector<uint8_t>& key, uint8_t send_direction);

  std::vector<uint8_t> Seal(const std::vector<uint8_t>& plain);
  // The plaintext, or nothing: too short, another version or direction, a
  // wrong key or any changed byte, another session, a counter seen before.
  std::optional<std::vector<uint8_t>> Open(const uint8_t* data, size_t size);

  uint64_t rejected() const { return rejected_; }
  uint64_t replayed() const { return replayed_; }  // of those, authentic but seen before (or too old)

 private:
  static std::array<uint8_t, 32> SessionKey(const std::array<uint8_t, 32>& key, const uint8_t* salt, uint8_t direction);
  std::optional<std::vector<uint8_t>> Reject();

  std::array<uint8_t, 32> key_{};
  uint8_t send_direction_ = 0;
  std::array<uint8_t, 8> salt_{};
  std::array<uint8_t, 32> send_key_{};
  uint64_t counter_ = 0;
  // The peer's session, locked on its first authentic datagram.
  bool locked_ = false;
  std::array<uint8_t, 8> peer_salt_{};
  std::array<uint8_t, 32> peer_key_{};
  uint64_t highest_ = 0;                   // highest counter opened
  std::vector<uint64_t> window_ = std::vector<uint64_t>(kReplayWindow / 64, 0);  // bit per counter, by counter % window
  uint64_t rejected_ = 0, replayed_ = 0;
};


}  // namespace knotcast::net

#endif  // KNOTCAST_NET_DATAGRAM_SEAL_H_
