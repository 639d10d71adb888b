#pragma once
// Seeded random numbers (xoshiro256**), always passed explicitly; state is saved in checkpoints.
#include <array>
#include <cmath>
#include <cstdint>

namespace evn {

class Rng {
 public:
  explicit Rng(uint64_t seed = 0) { seed_with(seed); }
  void seed_with(uint64_t seed) {
    uint64_t z = seed;
    for (auto& s : s_) s = splitmix(z);
    has_spare_ = false;
  }
  uint64_t next_u64() {
    const uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  double uniform() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }  // [0, 1)
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  uint64_t below(uint64_t n) { return n ? next_u64() % n : 0; }  // slight bias is fine at our n
  double normal() {  // Box-Muller, caches the second value
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u1 = uniform(), u2 = uniform();
    if (u1 < 1e-300) u1 = 1e-300;
    double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(2.0 * M_PI * u2);
    has_spare_ = true;
    return r * std::cos(2.0 * M_PI * u2);
  }

  // Serialisable state: 4 words + spare flag + spare bits.
  std::array<uint64_t, 6> state() const;
  void set_state(const std::array<uint64_t, 6>& st);

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static uint64_t splitmix(uint64_t& z) {
    uint64_t r = (z += 0x9e3779b97f4a7c15ULL);
    r = (r ^ (r >> 30)) * 0xbf58476d1ce4e5b9ULL;
    r = (r ^ (r >> 27)) * 0x94d049bb133111ebULL;
    return r ^ (r >> 31);
  }
  std::array<uint64_t, 4> s_{};
  bool has_spare_ = false;
  double spare_ = 0.0;
};

inline std::array<uint64_t, 6> Rng::state() const {
  uint64_t bits;
  static_assert(sizeof(bits) == sizeof(spare_));
  __builtin_memcpy(&bits, &spare_, sizeof(bits));
  return {s_[0], s_[1], s_[2], s_[3], has_spare_ ? 1u : 0u, bits};
}
inline void Rng::set_state(const std::array<uint64_t, 6>& st) {
  for (int i = 0; i < 4; ++i) s_[i] = st[i];
  has_spare_ = st[4] != 0;
  __builtin_memcpy(&spare_, &st[5], sizeof(spare_));
}

}  // namespace evn
