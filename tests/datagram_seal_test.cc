// The datagram seal (net/src/datagram_seal.h) against what an attacker on
// the path can do: change, cut, replay, reorder, inject another session, or
// hold the wrong key.
#include "datagram_seal.h"

#include <gtest/gtest.h>

#include "knotcast/net.h"

#include <filesystem>
#include <sys/stat.h>

namespace knotcast::net {
namespace {

std::vector<uint8_t> Key(uint8_t fill) { return std::vector<uint8_t>(kSealKeyBytes, fill); }

std::vector<uint8_t> Plain(int i) {
  std::vector<uint8_t> p(10 + i % 50);
  for (size_t k = 0; k < p.size(); ++k) p[k] = uint8_t(i * 31 + k);
  return p;
}

TEST(DatagramSealTest, OpensWhatWasSealedOnceAndInAnyOrder) {
  auto tx = DatagramSeal::Create(Key(1), 0), rx = DatagramSeal::Create(Key(1), 1);
  ASSERT_TRUE(tx.ok() && rx.ok());
  std::vector<std::vector<uint8_t>> sealed;
  for (int i = 0; i < 300; ++i) sealed.push_back(tx->Seal(Plain(i)));
  EXPECT_EQ(sealed[0].size(), Plain(0).size() + kSealOverhead);
  // Reordered within the window: every one opens, to its plaintext.
  for (int i = 0; i < 300; i += 2) {
    const int j = i + 1 < 300 ? i + 1 : i;
    for (int k : {j, i}) {
      auto p = rx->Open(sealed[k].data(), sealed[k].size());
      ASSERT_TRUE(p.has_value()) << k;
      EXPECT_EQ(*p, Plain(k));
    }
  }
  EXPECT_EQ(rx->rejected(), 0u);
  // The whole capture again: every one refused as a replay.
  for (const auto& s : sealed) EXPECT_FALSE(rx->Open(s.data(), s.size()).has_value());
  EXPECT_EQ(rx->rejected(), 300u);
  EXPECT_EQ(rx->replayed(), 300u);
}

TEST(DatagramSealTest, ChangedCutWrongKeyOtherDirectionOtherSessionAreRefused) {
  auto tx = DatagramSeal::Create(Key(1), 0), rx = DatagramSeal::Create(Key(1), 1);
  auto wrong = DatagramSeal::Create(Key(2), 0), backwards = DatagramSeal::Create(Key(1), 1);
  ASSERT_TRUE(tx.ok() && rx.ok() && wrong.ok() && backwards.ok());
  const std::vector<uint8_t> first = tx->Seal(Plain(0));
  ASSERT_TRUE(rx->Open(first.data(), first.size()).has_value());  // the session is locked
  const std::vector<uint8_t> good = tx->Seal(Plain(1));
  for (size_t at = 0; at < good.size(); ++at) {  // any one bit of any byte
    std::vector<uint8_t> bad = good;
    bad[at] ^= 0x01;
    EXPECT_FALSE(rx->Open(bad.data(), bad.size()).has_value()) << "byte " << at;
  }
  for (size_t n = 0; n < good.size(); ++n) EXPECT_FALSE(rx->Open(good.data(), n).has_value()) << "cut to " << n;
  const std::vector<uint8_t> w = wrong->Seal(Plain(1));
  EXPECT_FALSE(rx->Open(w.data(), w.size()).has_value()) << "wrong key";
  const std::vector<uint8_t> b = backwards->Seal(Plain(1));
  EXPECT_FALSE(rx->Open(b.data(), b.size()).has_value()) << "the receiver's own direction";
  auto other = DatagramSeal::Create(Key(1), 0);  // another session under the same key
  ASSERT_TRUE(other.ok());
  const std::vector<uint8_t> o = other->Seal(Plain(1));
  EXPECT_FALSE(rx->Open(o.data(), o.size()).has_value()) << "another session";
  // Nothing refused changed the state: the genuine datagram still opens.
  auto p = rx->Open(good.data(), good.size());
  ASSERT_TRUE(p.has_value());
  EXPECT_EQ(*p, Plain(1));
}

TEST(DatagramSealTest, CountersBelowTheWindowAreRefused) {
  auto tx = DatagramSeal::Create(Key(3), 0), rx = DatagramSeal::Create(Key(3), 1);
  ASSERT_TRUE(tx.ok() && rx.ok());
  const std::vector<uint8_t> old = tx->Seal(Plain(0));
  for (uint64_t i = 1; i <= kReplayWindow; ++i) {
    const std::vector<uint8_t> s = tx->Seal(Plain(int(i)));
    ASSERT_TRUE(rx->Open(s.data(), s.size()).has_value());
  }
  EXPECT_FALSE(rx->Open(old.data(), old.size()).has_value()) << "older than the window: refused, never opened";
  EXPECT_GE(kReplayWindow, 64u);
}

TEST(DatagramSealTest, KeysAreCheckedAndWrittenPrivately) {
  EXPECT_FALSE(DatagramSeal::Create(std::vector<uint8_t>(31, 1), 0).ok());
  EXPECT_FALSE(DatagramSeal::Create(Key(1), 2).ok());
  const std::string dir = ::testing::TempDir() + "/seal_keys";
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/k.key";
  std::filesystem::remove(path);
  ASSERT_TRUE(WriteNewSealKey(path).ok());
  struct stat st;
  ASSERT_EQ(stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  EXPECT_EQ(st.st_size, 32);
  EXPECT_FALSE(WriteNewSealKey(path).ok()) << "an existing key is never overwritten";
  auto key = ReadSealKey(path);
  ASSERT_TRUE(key.ok());
  EXPECT_EQ(key->size(), kSealKeyBytes);
  std::FILE* f = std::fopen((dir + "/short.key").c_str(), "wb");
  std::fwrite("abc", 1, 3, f);
  std::fclose(f);
  EXPECT_FALSE(ReadSealKey(dir + "/short.key").ok());
  EXPECT_FALSE(ReadSealKey(dir + "/missing.key").ok());
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace knotcast::net
