// Authenticated encryption of datagrams under a pre-shared 32-byte key
// (libsodium's ChaCha20-Poly1305, IETF). Each side of a stream seals what it
// sends in its own direction (0: media, 1: feedback) under a session key
// derived from the key and its random 8-byte session salt (BLAKE2b), with its
// packet counter as the nonce, so that no nonce is used twice under a key
// however many sessions share it. The header is the associated data:
//
//   'K' | version 2 | direction | salt (8) | echo (8) | counter (8, little-endian) | ciphertext | tag (16)
//
// `echo` is the peer's salt as this side last learned it (zero before), so
// a datagram proves it was sealed after its sender heard from this session:
// a capture of another session, replayed to a fresh side, never echoes the
// fresh side's salt. Open() takes only the opposite direction; a datagram is
// *bound* when it echoes this side's salt. The first bound one locks the
// peer's session (a later salt is another sender or an old capture), and each
// counter is taken once: a window of the last kReplayWindow counters, older
// ones refused. An authentic datagram that is not bound (the peer's first
// round trip, or a replay of another session) is given back as kUnbound with
// the salt to echo in a reply, and nothing else changes.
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
constexpr size_t kSealSaltBytes = 8;
constexpr size_t kSealHeaderBytes = 3 + 2 * kSealSaltBytes + 8;
constexpr size_t kSealTagBytes = 16;
constexpr size_t kSealOverhead = kSealHeaderBytes + kSealTagBytes;
constexpr uint64_t kReplayWindow = 1024;

using SealSalt = std::array<uint8_t, kSealSaltBytes>;

class DatagramSeal {
 public:
  struct Opened {
    enum Kind { kRejected, kUnbound, kBound } kind = kRejected;
    std::vector<uint8_t> plain;  // kBound, kUnbound: the authentic plaintext
    SealSalt peer_salt{};        // kUnbound: what a reply echoes (SealReply)
  };

  // `key` must be kSealKeyBytes; `send_direction` 0 or 1.
  static Result<DatagramSeal> Create(const std::vector<uint8_t>& key, uint8_t send_direction);

  // Sealed for the locked peer (echo zero before the lock).
  std::vector<uint8_t> Seal(const std::vector<uint8_t>& plain);
  // Sealed to echo `peer_salt`: the answer to a kUnbound datagram.
  std::vector<uint8_t> SealReply(const std::vector<uint8_t>& plain, const SealSalt& peer_salt);
  // kRejected: too short, another version or direction, a wrong key or any
  // changed byte, another session than the locked one, a counter seen before.
  Opened Open(const uint8_t* data, size_t size);

  bool locked() const { return locked_; }
  const SealSalt& salt() const { return salt_; }
  uint64_t rejected() const { return rejected_; }
  uint64_t replayed() const { return replayed_; }  // of those, authentic but seen before (or too old)
  uint64_t unbound() const { return unbound_; }    // authentic, not bound (not in rejected)

 private:
  static std::array<uint8_t, 32> SessionKey(const std::array<uint8_t, 32>& key, const uint8_t* salt, uint8_t direction);
  std::vector<uint8_t> SealEchoing(const std::vector<uint8_t>& plain, const SealSalt& echo);
  Opened Reject();

  std::array<uint8_t, 32> key_{};
  uint8_t send_direction_ = 0;
  SealSalt salt_{};
  std::array<uint8_t, 32> send_key_{};
  uint64_t counter_ = 0;
  // The peer's session, locked on its first bound datagram.
  bool locked_ = false;
  SealSalt peer_salt_{};
  std::array<uint8_t, 32> peer_key_{};
  uint64_t highest_ = 0;                   // highest counter opened
  std::vector<uint64_t> window_ = std::vector<uint64_t>(kReplayWindow / 64, 0);  // bit per counter, by counter % window
  uint64_t rejected_ = 0, replayed_ = 0, unbound_ = 0;
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_DATAGRAM_SEAL_H_
