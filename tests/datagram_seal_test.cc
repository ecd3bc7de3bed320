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

// The round trip that binds a sender to a receiver: its first datagram is
// authentic but not taken; the receiver's answer echoes the sender's session.
void Bind(DatagramSeal* tx, DatagramSeal* rx) {
  const std::vector<uint8_t> hello = tx->Seal(Plain(99));
  DatagramSeal::Opened first = rx->Open(hello.data(), hello.size());
  ASSERT_EQ(first.kind, DatagramSeal::Opened::kUnbound);
  EXPECT_EQ(first.plain, Plain(99));
  const std::vector<uint8_t> answer = rx->SealReply(Plain(98), first.peer_salt);
  DatagramSeal::Opened back = tx->Open(answer.data(), answer.size());
  ASSERT_EQ(back.kind, DatagramSeal::Opened::kBound);
  EXPECT_EQ(back.plain, Plain(98));
  EXPECT_TRUE(tx->locked());
  EXPECT_FALSE(rx->locked()) << "the receiver locks on the first datagram that echoes it";
}

TEST(DatagramSealTest, OpensWhatWasSealedOnceAndInAnyOrder) {
  auto tx = DatagramSeal::Create(Key(1), 0), rx = DatagramSeal::Create(Key(1), 1);
  ASSERT_TRUE(tx.ok() && rx.ok());
  Bind(&*tx, &*rx);
  ASSERT_FALSE(HasFailure());
  std::vector<std::vector<uint8_t>> sealed;
  for (int i = 0; i < 300; ++i) sealed.push_back(tx->Seal(Plain(i)));
  EXPECT_EQ(sealed[0].size(), Plain(0).size() + kSealOverhead);
  // Reordered within the window: every one opens, to its plaintext.
  for (int i = 0; i < 300; i += 2) {
    const int j = i + 1 < 300 ? i + 1 : i;
    for (int k : {j, i}) {
      auto p = rx->Open(sealed[k].data(), sealed[k].size());
      ASSERT_EQ(p.kind, DatagramSeal::Opened::kBound) << k;
      EXPECT_EQ(p.plain, Plain(k));
    }
  }
  EXPECT_EQ(rx->rejected(), 0u);
  // The whole capture again: every one refused as a replay.
  for (const auto& s : sealed) EXPECT_EQ(rx->Open(s.data(), s.size()).kind, DatagramSeal::Opened::kRejected);
  EXPECT_EQ(rx->rejected(), 300u);
  EXPECT_EQ(rx->replayed(), 300u);
}

TEST(DatagramSealTest, ChangedCutWrongKeyOtherDirectionOtherSessionAreRefused) {
  auto tx = DatagramSeal::Create(Key(1), 0), rx = DatagramSeal::Create(Key(1), 1);
  auto wrong = DatagramSeal::Create(Key(2), 0), backwards = DatagramSeal::Create(Key(1), 1);
  ASSERT_TRUE(tx.ok() && rx.ok() && wrong.ok() && backwards.ok());
  Bind(&*tx, &*rx);
  const std::vector<uint8_t> first = tx->Seal(Plain(0));
  ASSERT_EQ(rx->Open(first.data(), first.size()).kind, DatagramSeal::Opened::kBound);  // the session is locked
  const std::vector<uint8_t> good = tx->Seal(Plain(1));
  for (size_t at = 0; at < good.size(); ++at) {  // any one bit of any byte
    std::vector<uint8_t> bad = good;
    bad[at] ^= 0x01;
    EXPECT_EQ(rx->Open(bad.data(), bad.size()).kind, DatagramSeal::Opened::kRejected) << "byte " << at;
  }
  for (size_t n = 0; n < good.size(); ++n)
    EXPECT_EQ(rx->Open(good.data(), n).kind, DatagramSeal::Opened::kRejected) << "cut to " << n;
  const std::vector<uint8_t> w = wrong->Seal(Plain(1));
  EXPECT_EQ(rx->Open(w.data(), w.size()).kind, DatagramSeal::Opened::kRejected) << "wrong key";
  const std::vector<uint8_t> b = backwards->Seal(Plain(1));
  EXPECT_EQ(rx->Open(b.data(), b.size()).kind, DatagramSeal::Opened::kRejected) << "the receiver's own direction";
  auto other = DatagramSeal::Create(Key(1), 0);  // another session under the same key
  ASSERT_TRUE(other.ok());
  const std::vector<uint8_t> o = other->Seal(Plain(1));
  EXPECT_EQ(rx->Open(o.data(), o.size()).kind, DatagramSeal::Opened::kRejected) << "another session";
  // Nothing refused changed the state: the genuine datagram still opens.
  auto p = rx->Open(good.data(), good.size());
  ASSERT_EQ(p.kind, DatagramSeal::Opened::kBound);
  EXPECT_EQ(p.plain, Plain(1));
  EXPECT_EQ(rx->unbound(), 1u) << "only the first round trip";
}

TEST(DatagramSealTest, ACaptureReplayedToAFreshSideIsNeverTaken) {
  auto tx = DatagramSeal::Create(Key(4), 0), rx = DatagramSeal::Create(Key(4), 1);
  ASSERT_TRUE(tx.ok() && rx.ok());
  Bind(&*tx, &*rx);
  std::vector<std::vector<uint8_t>> media, feedback;
  for (int i = 0; i < 100; ++i) {
    media.push_back(tx->Seal(Plain(i)));
    ASSERT_EQ(rx->Open(media.back().data(), media.back().size()).kind, DatagramSeal::Opened::kBound);
    feedback.push_back(rx->Seal(Plain(i + 1)));
    ASSERT_EQ(tx->Open(feedback.back().data(), feedback.back().size()).kind, DatagramSeal::Opened::kBound);
  }
  // The capture both ways, replayed to a receiver and a sender started
  // afterwards under the same key: authentic, never bound, nothing locked.
  auto fresh_rx = DatagramSeal::Create(Key(4), 1), fresh_tx = DatagramSeal::Create(Key(4), 0);
  ASSERT_TRUE(fresh_rx.ok() && fresh_tx.ok());
  for (const auto& m : media) EXPECT_EQ(fresh_rx->Open(m.data(), m.size()).kind, DatagramSeal::Opened::kUnbound);
  for (const auto& f : feedback) EXPECT_EQ(fresh_tx->Open(f.data(), f.size()).kind, DatagramSeal::Opened::kUnbound);
  EXPECT_FALSE(fresh_rx->locked());
  EXPECT_FALSE(fresh_tx->locked());
  EXPECT_EQ(fresh_rx->unbound(), 100u);
  // Its answer to the replay echoes the old session, which no live sender
  // holds; the old sender, still locked to its receiver, refuses it.
  DatagramSeal::Opened u = fresh_rx->Open(media[0].data(), media[0].size());
  const std::vector<uint8_t> answer = fresh_rx->SealReply(Plain(7), u.peer_salt);
  EXPECT_EQ(tx->Open(answer.data(), answer.size()).kind, DatagramSeal::Opened::kRejected);
  EXPECT_EQ(fresh_tx->Open(answer.data(), answer.size()).kind, DatagramSeal::Opened::kUnbound);
}

TEST(DatagramSealTest, CountersBelowTheWindowAreRefused) {
  auto tx = DatagramSeal::Create(Key(3), 0), rx = DatagramSeal::Create(Key(3), 1);
  ASSERT_TRUE(tx.ok() && rx.ok());
  Bind(&*tx, &*rx);
  const std::vector<uint8_t> old = tx->Seal(Plain(0));
  for (uint64_t i = 1; i <= kReplayWindow; ++i) {
    const std::vector<uint8_t> s = tx->Seal(Plain(int(i)));
    ASSERT_EQ(rx->Open(s.data(), s.size()).kind, DatagramSeal::Opened::kBound);
  }
  EXPECT_EQ(rx->Open(old.data(), old.size()).kind, DatagramSeal::Opened::kRejected)
      << "older than the window: refused, never opened";
  EXPECT_EQ(rx->replayed(), 1u);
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
