// The receiver's duplicate window against a slow reference: a set of every
// number seen, with anything older than the window counted as seen.
#include "seq_window.h"

#include <gtest/gtest.h>

#include <random>
#include <set>

namespace knotcast::net {
namespace {

TEST(SeqWindowTest, SecondCopiesAreRefusedWhateverTheOrder) {
  SeqWindow w;
  EXPECT_TRUE(w.Accept(10));
  EXPECT_FALSE(w.Accept(10));
  EXPECT_TRUE(w.Accept(13));
  EXPECT_TRUE(w.Accept(11));  // late, not a copy
  EXPECT_FALSE(w.Accept(11));
  EXPECT_TRUE(w.Accept(12));
  EXPECT_FALSE(w.Accept(13));
}

TEST(SeqWindowTest, NumbersOlderThanTheWindowAreRefused) {
  SeqWindow w;
  EXPECT_TRUE(w.Accept(5000));
  EXPECT_FALSE(w.Accept(5000 - SeqWindow::kSize));
  EXPECT_TRUE(w.Accept(5000 - SeqWindow::kSize + 1));
  EXPECT_TRUE(w.Accept(5000 + 10 * SeqWindow::kSize));  // a jump forgets everything before
  EXPECT_FALSE(w.Accept(5000));
  EXPECT_TRUE(w.Accept(UINT32_MAX));
  EXPECT_FALSE(w.Accept(UINT32_MAX));
}

TEST(SeqWindowTest, AgreesWithASetOfEverythingSeen) {
  std::mt19937 rng(4);
  SeqWindow w;
  std::set<uint32_t> seen;
  uint32_t top = 0;
  bool any = false;
  for (int i = 0; i < 200000; ++i) {
    // Mostly nearby numbers, some copies, some far back, a few long jumps.
    uint32_t seq = top + rng() % 40;
    if (rng() % 4 == 0) seq = top > 30 ? top - rng() % 30 : 0;
    if (rng() % 500 == 0) seq = top > 3000 ? top - 1000 - rng() % 100 : top;
    if (rng() % 5000 == 0) seq = top + 2000 + rng() % 3000;
    const bool fresh = !seen.count(seq) && !(any && seq < top && top - seq >= SeqWindow::kSize);
    ASSERT_EQ(w.Accept(seq), fresh) << "at " << i << ", seq " << seq << ", top " << top;
    seen.insert(seq);
    if (!any || seq > top) top = seq, any = true;
  }
}

}  // namespace
}  // namespace knotcast::net
