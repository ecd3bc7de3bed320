#include "datagram_seal.h"

#include "knotcast/net.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <string>

#include <sodium.h>

namespace knotcast::net {
namespace {

constexpr uint8_t kMagic = 'K';
constexpr uint8_t kSealVersion = 2;
constexpr size_t kCounterAt = 3 + 2 * kSealSaltBytes;

bool SodiumReady() {
  static const bool ready = sodium_init() >= 0;
  return ready;
}

void Nonce(uint64_t counter, uint8_t* nonce) {  // 12 bytes: 4 zero, the counter little-endian
  std::memset(nonce, 0, crypto_aead_chacha20poly1305_IETF_NPUBBYTES);
  for (int i = 0; i < 8; ++i) nonce[4 + i] = uint8_t(counter >> (8 * i));
}

}  // namespace

static_assert(crypto_aead_chacha20poly1305_IETF_ABYTES == kSealTagBytes, "tag size");
static_assert(crypto_aead_chacha20poly1305_IETF_KEYBYTES == kSealKeyBytes, "key size");

std::array<uint8_t, 32> DatagramSeal::SessionKey(const std::array<uint8_t, 32>& key, const uint8_t* salt,
                                                 uint8_t direction) {
  uint8_t input[9];
  std::memcpy(input, salt, 8);
  input[8] = direction;
  std::array<uint8_t, 32> out{};
  crypto_generichash(out.data(), out.size(), input, sizeof input, key.data(), key.size());
  return out;
}

Result<DatagramSeal> DatagramSeal::Create(const std::vector<uint8_t>& key, uint8_t send_direction) {
  if (!SodiumReady()) return IoError("libsodium cannot be initialised");
  if (key.size() != kSealKeyBytes) return InvalidArgument("a key is " + std::to_string(kSealKeyBytes) + " bytes");
  if (send_direction > 1) return InvalidArgument("direction must be 0 or 1");
  DatagramSeal s;
  std::memcpy(s.key_.data(), key.data(), kSealKeyBytes);
  s.send_direction_ = send_direction;
  // A zero salt would read as "no echo yet".
  do randombytes_buf(s.salt_.data(), s.salt_.size());
  while (s.salt_ == SealSalt{});
  s.send_key_ = SessionKey(s.key_, s.salt_.data(), send_direction);
  return s;
}

std::vector<uint8_t> DatagramSeal::Seal(const std::vector<uint8_t>& plain) {
  return SealEchoing(plain, locked_ ? peer_salt_ : SealSalt{});
}

std::vector<uint8_t> DatagramSeal::SealReply(const std::vector<uint8_t>& plain, const SealSalt& peer_salt) {
  return SealEchoing(plain, peer_salt);
}

std::vector<uint8_t> DatagramSeal::SealEchoing(const std::vector<uint8_t>& plain, const SealSalt& echo) {
  const uint64_t counter = counter_++;
  std::vector<uint8_t> out(kSealHeaderBytes + plain.size() + kSealTagBytes);
  out[0] = kMagic, out[1] = kSealVersion, out[2] = send_direction_;
  std::memcpy(&out[3], salt_.data(), kSealSaltBytes);
  std::memcpy(&out[3 + kSealSaltBytes], echo.data(), kSealSaltBytes);
  for (int i = 0; i < 8; ++i) out[kCounterAt + i] = uint8_t(counter >> (8 * i));
  uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES];
  Nonce(counter, nonce);
  unsigned long long clen = 0;
  crypto_aead_chacha20poly1305_ietf_encrypt(out.data() + kSealHeaderBytes, &clen, plain.data(), plain.size(),
                                            out.data(), kSealHeaderBytes, nullptr, nonce, send_key_.data());
  out.resize(kSealHeaderBytes + size_t(clen));
  return out;
}

DatagramSeal::Opened DatagramSeal::Reject() {
  ++rejected_;
  return Opened{};
}

DatagramSeal::Opened DatagramSeal::Open(const uint8_t* data, size_t size) {
  if (size < kSealOverhead || size > 65536) return Reject();
  if (data[0] != kMagic || data[1] != kSealVersion || data[2] != (send_direction_ ^ 1)) return Reject();
  const uint8_t* salt = data + 3;
  if (locked_ && std::memcmp(salt, peer_salt_.data(), kSealSaltBytes) != 0) return Reject();
  const bool bound = std::memcmp(data + 3 + kSealSaltBytes, salt_.data(), kSealSaltBytes) == 0;
  uint64_t counter = 0;
  for (int i = 0; i < 8; ++i) counter |= uint64_t(data[kCounterAt + i]) << (8 * i);
  // Too old for the window, or seen: refused before any decryption work.
  const bool too_old = locked_ && highest_ >= kReplayWindow && counter <= highest_ - kReplayWindow;
  auto seen = [&] { return (window_[(counter % kReplayWindow) / 64] >> (counter % 64)) & 1; };
  if (bound && locked_ && (too_old || (counter <= highest_ && seen()))) {
    ++replayed_;
    return Reject();
  }
  const std::array<uint8_t, 32> key = locked_ ? peer_key_ : SessionKey(key_, salt, data[2]);
  uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES];
  Nonce(counter, nonce);
  Opened out;
  out.plain.resize(size - kSealOverhead);
  unsigned long long plen = 0;
  if (crypto_aead_chacha20poly1305_ietf_decrypt(out.plain.data(), &plen, nullptr, data + kSealHeaderBytes,
                                                size - kSealHeaderBytes, data, kSealHeaderBytes, nonce,
                                                key.data()) != 0)
    return Reject();
  out.plain.resize(size_t(plen));
  if (!bound) {
    ++unbound_;
    out.kind = Opened::kUnbound;
    std::memcpy(out.peer_salt.data(), salt, kSealSaltBytes);
    return out;
  }
  if (!locked_) {
    locked_ = true;
    std::memcpy(peer_salt_.data(), salt, kSealSaltBytes);
    peer_key_ = key;
    highest_ = counter;
  }
  if (counter > highest_) {
    // Clear the bits of the counters the window moves past.
    for (uint64_t c = highest_ + 1; c <= counter && c <= highest_ + kReplayWindow; ++c)
      window_[(c % kReplayWindow) / 64] &= ~(uint64_t(1) << (c % 64));
    highest_ = counter;
  }
  window_[(counter % kReplayWindow) / 64] |= uint64_t(1) << (counter % 64);
  out.kind = Opened::kBound;
  return out;
}

Result<std::vector<uint8_t>> ReadSealKey(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return IoError("cannot read key file " + path);
  std::vector<uint8_t> key(kSealKeyBytes + 1);
  f.read(reinterpret_cast<char*>(key.data()), std::streamsize(key.size()));
  if (size_t(f.gcount()) != kSealKeyBytes)
    return InvalidArgument(path + " is not a key: a key file holds exactly 32 bytes (knotcast keygen)");
  key.resize(kSealKeyBytes);
  return key;
}

Status WriteNewSealKey(const std::string& path) {
  if (!SodiumReady()) return IoError("libsodium cannot be initialised");
  std::array<uint8_t, kSealKeyBytes> key{};
  randombytes_buf(key.data(), key.size());
  // O_EXCL: never overwrite (a key in use); 0600: nobody else reads it.
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL, 0600);
  if (fd < 0) return IoError("cannot create " + path + (errno == EEXIST ? ": it exists" : ""));
  const bool ok = ::fchmod(fd, 0600) == 0 && ::write(fd, key.data(), key.size()) == ssize_t(key.size()) && ::fsync(fd) == 0;
  ::close(fd);
  sodium_memzero(key.data(), key.size());
  if (!ok) {
    ::unlink(path.c_str());
    return IoError("cannot write " + path);
  }
  return Status::Ok();
}

}  // namespace knotcast::net
