// Tensor views, safetensors round trips and malformed files, half/bfloat16 conversion, Rng.
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>

#include "core/file_io.h"
#include "core/rng.h"
#include "core/safetensors.h"
#include "core/sha1.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {

std::string tmp_path(const std::string& name) {
  return (std::filesystem::temp_directory_path() / ("evn_test_" + std::to_string(::getpid()) + "_" + name)).string();
}

TEST(Tensor, AlignedViewsAndChecks) {
  Tensor t({4, 3, 2, 2});
  EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data()) % 64, 0u);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = static_cast<float>(i);
  Tensor v = t.slice_batch(1, 3);
  EXPECT_EQ(v.shape(), (Shape{2, 3, 2, 2}));
  EXPECT_EQ(v[0], 12.f);
  v[0] = -1;
  EXPECT_EQ(t[12], -1.f);  // a view, not a copy
  EXPECT_THROW(t.slice_batch(2, 5), Error);
  EXPECT_THROW(t.reshape({5, 5}), Error);
  try {
    check_shape("myop", "input", t, {1, 2});
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "[myop] input has shape [4,3,2,2], expected [1,2]");
  }
}

TEST(Half, ConversionsRoundToNearestEven) {
  EXPECT_EQ(float_to_half(1.0f), 0x3c00);
  EXPECT_EQ(float_to_half(-2.0f), 0xc000);
  EXPECT_EQ(float_to_half(65504.f), 0x7bff);
  EXPECT_EQ(float_to_half(1e6f), 0x7c00);                 // overflow -> inf
  EXPECT_EQ(float_to_half(5.96046448e-8f), 0x0001);       // smallest subnormal
  EXPECT_EQ(float_to_half(1.0f + 1.0f / 2048), 0x3c00);   // tie -> even
  EXPECT_EQ(float_to_half(1.0f + 3.0f / 2048), 0x3c02);   // tie -> even (up)
  for (uint32_t h = 0; h < 0x7c00; ++h) EXPECT_EQ(float_to_half(half_to_float(static_cast<uint16_t>(h))), h);
  EXPECT_EQ(float_to_bfloat16(1.0f), 0x3f80);
  EXPECT_EQ(bfloat16_to_float(float_to_bfloat16(3.140625f)), 3.140625f);
  EXPECT_TRUE(std::isnan(bfloat16_to_float(float_to_bfloat16(std::nanf("")))));
}

TEST(SafeTensors, RoundTripAllDtypesAndMetadata) {
  Rng rng(1);
  Tensor a = test::random_tensor<float>({3, 4}, rng);
  Tensor e({0, 5});
  TensorT<int64_t> i({3});
  i[0] = -7; i[1] = 1LL << 40; i[2] = 3;
  SafeTensors st;
  st.put("a", a);
  st.put("a16", a, DType::kF16);
  st.put("abf", a, DType::kBF16);
  st.put("empty", e);
  st.put_i64("i", i);
  st.metadata()["format"] = "pt";
  const std::string path = tmp_path("rt.safetensors");
  st.save(path);
  SafeTensors r = SafeTensors::load(path);
  EXPECT_TRUE(test::all_close(r.get("a"), a, 0, 0));
  EXPECT_TRUE(test::all_close(r.get("a16"), a, 1e-3, 1e-3));
  EXPECT_TRUE(test::all_close(r.get("abf"), a, 1e-2, 1e-2));
  EXPECT_EQ(r.get("empty").shape(), (Shape{0, 5}));
  EXPECT_EQ(r.get_i64("i")[1], 1LL << 40);
  EXPECT_EQ(r.metadata().at("format"), "pt");
  EXPECT_EQ(r.entry("a16").dtype, DType::kF16);
  // Header length is a multiple of 8 and the file parses as its own serialisation.
  const auto bytes = read_file(path);
  uint64_t hl;
  std::memcpy(&hl, bytes.data(), 8);
  EXPECT_EQ(hl % 8, 0u);
  EXPECT_THROW(r.get("missing"), Error);
  EXPECT_THROW(r.get_i64("a"), Error);
  std::filesystem::remove(path);
}

std::vector<uint8_t> make_file(const std::string& header, size_t data_bytes) {
  std::vector<uint8_t> f(8 + header.size() + data_bytes, 0);
  const uint64_t n = header.size();
  std::memcpy(f.data(), &n, 8);
  std::memcpy(f.data() + 8, header.data(), header.size());
  return f;
}

void expect_error(const std::vector<uint8_t>& f, const std::string& needle) {
  try {
    SafeTensors::parse(f.data(), f.size(), "bad.safetensors");
    FAIL() << "no throw, expected: " << needle;
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("bad.safetensors"), std::string::npos) << e.what();
  }
}

TEST(SafeTensors, MalformedFilesGiveClearErrors) {
  expect_error({1, 2, 3}, "shorter than the 8-byte header");
  expect_error(make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", 4), "outside the data section");
  expect_error(make_file(R"({"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})", 8), "needs 12");
  expect_error(make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})", 12),
               "overlap");
  expect_error(make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", 8), "hole");
  expect_error(make_file(R"({"a":{"dtype":"U8","shape":[1],"data_offsets":[0,1]}})", 1), "unsupported dtype 'U8'");
  expect_error(make_file(R"({"a":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}})", 4), "non-integer or negative");
  expect_error(make_file(R"({"a":)", 0), "not valid JSON");
  expect_error(make_file(R"({"a":{"dtype":"F32"}})", 0), "lacks dtype, shape or data_offsets");
  auto f = make_file("{}", 0);
  uint64_t huge = 1ULL << 62;
  std::memcpy(f.data(), &huge, 8);
  expect_error(f, "exceeds the file size");
}

TEST(FileIo, AtomicWriteReplacesWholeFile) {
  const std::string path = tmp_path("atomic.bin");
  write_file_atomic(path, "first version", 13);
  write_file_atomic(path, "v2", 2);
  auto b = read_file(path);
  EXPECT_EQ(std::string(b.begin(), b.end()), "v2");
  for (const auto& e : std::filesystem::directory_iterator(std::filesystem::temp_directory_path()))
    EXPECT_EQ(e.path().filename().string().find(".evn_test_" + std::to_string(::getpid()) + "_atomic.bin.tmp"),
              std::string::npos);
  std::filesystem::remove(path);
  EXPECT_THROW(read_file(path), Error);
  EXPECT_THROW(write_file_atomic("/nonexistent-dir/x.bin", "x", 1), Error);
}

// A data root whose sequences are links to directories elsewhere (how one reuses recordings
// without copying them) lists the linked files; unfinished "*.partial" parts, files deeper than
// the bound, dangling links and files keep() rejects do not appear; the order is sorted.
TEST(FileIo, FindFilesFollowsDirectoryLinksAndSkipsPartialParts) {
  namespace fs = std::filesystem;
  const fs::path base = tmp_path("find_files");
  fs::remove_all(base);
  const fs::path elsewhere = base / "elsewhere", root = base / "root";
  auto touch = [](const fs::path& p) {
    fs::create_directories(p.parent_path());
    write_file_atomic(p.string(), "x", 1);
  };
  touch(elsewhere / "seq-a" / "a-events_left.h5");
  touch(elsewhere / "seq-a" / "notes.txt");
  touch(root / "seq-b" / "b-events_left.h5");
  touch(root / "seq-c.partial" / "c-events_left.h5");
  touch(root / "1" / "2" / "3" / "deep-events_left.h5");  // 3 levels below root: listed
  touch(root / "1" / "2" / "3" / "4" / "deeper-events_left.h5");
  fs::create_directory_symlink(elsewhere / "seq-a", root / "seq-a");
  fs::create_symlink(base / "missing-events_left.h5", root / "dangling-events_left.h5");
  fs::create_directory_symlink(root, root / "1" / "loop");  // a cycle: the depth bound ends it
  auto is_events = [](const fs::path& p) {
    const std::string n = p.filename().string();
    return n.size() > 15 && n.compare(n.size() - 15, 15, "-events_left.h5") == 0;
  };
  const std::vector<std::string> got = find_files(root.string(), 3, is_events);
  const std::vector<std::string> want = {(root / "1" / "2" / "3" / "deep-events_left.h5").string(),
                                         (root / "1" / "loop" / "seq-a" / "a-events_left.h5").string(),
                                         (root / "1" / "loop" / "seq-b" / "b-events_left.h5").string(),
                                         (root / "seq-a" / "a-events_left.h5").string(),
                                         (root / "seq-b" / "b-events_left.h5").string()};
  EXPECT_EQ(got, want);
  EXPECT_EQ(find_files(root.string(), 1, is_events),
            (std::vector<std::string>{(root / "seq-a" / "a-events_left.h5").string(),
                                      (root / "seq-b" / "b-events_left.h5").string()}));
  EXPECT_TRUE(find_files(root.string(), 0, is_events).empty());
  try {
    find_files((base / "nowhere").string(), 3, is_events);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("nowhere: cannot list"), std::string::npos) << e.what();
  }
  fs::remove_all(base);
}

TEST(Rng, SeededRepeatableAndStateRestores) {
  Rng a(42), b(42), c(43);
  EXPECT_EQ(a.next_u64(), b.next_u64());
  EXPECT_NE(a.next_u64(), c.next_u64());
  a.normal();  // leaves a cached spare
  const auto st = a.state();
  const double n1 = a.normal(), u1 = a.uniform();
  Rng d;
  d.set_state(st);
  EXPECT_EQ(d.normal(), n1);
  EXPECT_EQ(d.uniform(), u1);
  double s = 0, ss = 0;
  Rng e(7);
  for (int i = 0; i < 20000; ++i) {
    const double x = e.normal();
    s += x;
    ss += x * x;
  }
  EXPECT_NEAR(s / 20000, 0, 0.03);
  EXPECT_NEAR(ss / 20000, 1, 0.05);
}

}  // namespace
}  // namespace evn

// FIPS 180-1 / RFC 3174 test vectors, the million-'a' one streamed in uneven pieces so every
// buffer boundary case is crossed.
TEST(Sha1, StandardVectorsAndStreaming) {
  EXPECT_EQ(evn::sha1_hex(""), "da39a3ee5e6b4b0d3255bfef95601890afd80709");
  EXPECT_EQ(evn::sha1_hex("abc"), "a9993e364706816aba3e25717850c26c9cd0d89d");
  EXPECT_EQ(evn::sha1_hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "84983e441c3bd26ebaae4aa1f95129e5e54670f1");
  evn::Sha1 h;
  const std::string a(1000, 'a');
  size_t done = 0;
  for (size_t step = 1; done < 1000000; step = step % 97 + 13) {
    const size_t n = std::min(step, 1000000 - done);
    h.update(a.data(), std::min(n, a.size()));
    done += std::min(n, a.size());
  }
  EXPECT_EQ(h.hex(), "34aa973cd4c4daa4f61eeb2bdbad27316534016f");
}
