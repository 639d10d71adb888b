#include "core/dist.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <vector>

#include "core/error.h"

#ifdef EVN_HAVE_MPI
#define OMPI_SKIP_MPICXX 1  // the C API only: the deprecated C++ bindings need libmpi_cxx
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>

#include "core/dynlib.h"
#endif

namespace evn::dist {

namespace {

#ifdef EVN_HAVE_MPI
// MPI is loaded (dlopen) only by a process an MPI launcher started: linked, its ~10 libraries
// cost every evnexus process ~6 ms of dynamic loading (a one-shot extraction is ~0.4 s). The calls
// below go through this table; under Open MPI the predefined handles are its objects' addresses.
struct Api {
  decltype(&::MPI_Init_thread) Init_thread;
  decltype(&::MPI_Comm_rank) Comm_rank;
  decltype(&::MPI_Comm_size) Comm_size;
  decltype(&::MPI_Finalized) Finalized;
  decltype(&::MPI_Finalize) Finalize;
  decltype(&::MPI_Error_string) Error_string;
  decltype(&::MPI_Sendrecv) Sendrecv;
  decltype(&::MPI_Send) Send;
  decltype(&::MPI_Recv) Recv;
  decltype(&::MPI_Bcast) Bcast;
  decltype(&::MPI_Gather) Gather;
  decltype(&::MPI_Gatherv) Gatherv;
  decltype(&::MPI_Barrier) Barrier;
  decltype(&::MPI_Abort) Abort;
#ifdef OPEN_MPI
  MPI_Comm comm_world;
  MPI_Datatype byte, chr, i32, f32, f64;
#endif
};
Api g_api{};

void load_mpi() {
  static const DynamicLibrary lib(EVN_MPI_LIBRARY, "this process was started by an MPI launcher");
  auto sym = [&](const char* name) { return lib.symbol(name); };
#define EVN_MPI_FN(f) g_api.f = reinterpret_cast<decltype(g_api.f)>(sym("MPI_" #f))
  EVN_MPI_FN(Init_thread); EVN_MPI_FN(Comm_rank); EVN_MPI_FN(Comm_size); EVN_MPI_FN(Finalized); EVN_MPI_FN(Finalize);
  EVN_MPI_FN(Error_string); EVN_MPI_FN(Sendrecv); EVN_MPI_FN(Send); EVN_MPI_FN(Recv); EVN_MPI_FN(Bcast); EVN_MPI_FN(Gather);
  EVN_MPI_FN(Gatherv); EVN_MPI_FN(Barrier); EVN_MPI_FN(Abort);
#undef EVN_MPI_FN
#ifdef OPEN_MPI
  g_api.comm_world = static_cast<MPI_Comm>(sym("ompi_mpi_comm_world"));
  g_api.byte = static_cast<MPI_Datatype>(sym("ompi_mpi_byte"));
  g_api.chr = static_cast<MPI_Datatype>(sym("ompi_mpi_char"));
  g_api.i32 = static_cast<MPI_Datatype>(sym("ompi_mpi_int"));
  g_api.f32 = static_cast<MPI_Datatype>(sym("ompi_mpi_float"));
  g_api.f64 = static_cast<MPI_Datatype>(sym("ompi_mpi_double"));
#endif
}

// The rest of this file calls MPI by its own names.
#define MPI_Init_thread g_api.Init_thread
#define MPI_Comm_rank g_api.Comm_rank
#define MPI_Comm_size g_api.Comm_size
#define MPI_Finalized g_api.Finalized
#define MPI_Finalize g_api.Finalize
#define MPI_Error_string g_api.Error_string
#define MPI_Sendrecv g_api.Sendrecv
#define MPI_Send g_api.Send
#define MPI_Recv g_api.Recv
#define MPI_Bcast g_api.Bcast
#define MPI_Gather g_api.Gather
#define MPI_Gatherv g_api.Gatherv
#define MPI_Barrier g_api.Barrier
#define MPI_Abort g_api.Abort
#ifdef OPEN_MPI
#undef MPI_COMM_WORLD
#undef MPI_BYTE
#undef MPI_CHAR
#undef MPI_INT
#undef MPI_FLOAT
#undef MPI_DOUBLE
#define MPI_COMM_WORLD (g_api.comm_world)
#define MPI_BYTE (g_api.byte)
#define MPI_CHAR (g_api.chr)
#define MPI_INT (g_api.i32)
#define MPI_FLOAT (g_api.f32)
#define MPI_DOUBLE (g_api.f64)
#endif
#endif

int g_rank = 0, g_size = 1;
bool g_mpi = false;  // MPI_Init done by us
CommStats g_stats;

// The world size a launcher announces (Open MPI's mpirun, PMI/PMIx as srun sets them), 0: none.
int launcher_size() {
  for (const char* k : {"OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "PMI_SIZE"})
    if (const char* v = std::getenv(k)) return std::atoi(v);
  if (std::getenv("PMIX_RANK")) return -1;  // PMIx without a size variable: ask MPI
  return 0;
}

#ifdef EVN_HAVE_MPI
template <class T>
MPI_Datatype mpi_type();
template <>
MPI_Datatype mpi_type<float>() { return MPI_FLOAT; }
template <>
MPI_Datatype mpi_type<double>() { return MPI_DOUBLE; }

void check(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char msg[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(rc, msg, &len);
  fail("dist", what, " failed on rank ", g_rank, ": ", std::string(msg, static_cast<size_t>(len)));
}
#endif

// Ring reduce-scatter, then all-gather. Chunk c = [n c / R, n (c + 1) / R) is summed starting at
// rank c and going round: ((v_c + v_{c+1}) + v_{c+2}) + ...; its total lands on rank c - 1, and
// the all-gather passes the totals on unchanged. 2 (R - 1) / R of the buffer sent per rank.
template <class T>
void ring_allreduce([[maybe_unused]] T* data, size_t n) {
  if (g_size == 1 || n == 0) return;
#ifdef EVN_HAVE_MPI
  const int R = g_size, r = g_rank, next = (r + 1) % R, prev = (r + R - 1) % R;
  auto off = [&](int c) { return static_cast<size_t>(static_cast<unsigned __int128>(n) * static_cast<unsigned>(c) / static_cast<unsigned>(R)); };
  auto len = [&](int c) { return off(c + 1) - off(c); };
  if (len(0) + 1 > static_cast<size_t>(std::numeric_limits<int>::max()))
    fail("dist::allreduce_sum", n, " elements over ", R, " ranks: a chunk exceeds MPI's int count");
  std::vector<T> in(len(R - 1) + 1);
  const MPI_Datatype dt = mpi_type<T>();
  for (int s = 0; s < R - 1; ++s) {
    const int cs = ((r - s) % R + R) % R, cr = ((r - s - 1) % R + R) % R;
    check(MPI_Sendrecv(data + off(cs), static_cast<int>(len(cs)), dt, next, 0, in.data(), static_cast<int>(len(cr)), dt, prev, 0,
                       MPI_COMM_WORLD, MPI_STATUS_IGNORE),
          "MPI_Sendrecv (reduce-scatter)");
    T* d = data + off(cr);
    for (size_t i = 0; i < len(cr); ++i) d[i] = in[i] + d[i];
    g_stats.bytes_sent += len(cs) * sizeof(T);
    ++g_stats.messages;
  }
  for (int s = 0; s < R - 1; ++s) {
    const int cs = ((r + 1 - s) % R + R) % R, cr = ((r - s) % R + R) % R;
    check(MPI_Sendrecv(data + off(cs), static_cast<int>(len(cs)), dt, next, 1, data + off(cr), static_cast<int>(len(cr)), dt, prev,
                       1, MPI_COMM_WORLD, MPI_STATUS_IGNORE),
          "MPI_Sendrecv (all-gather)");
    g_stats.bytes_sent += len(cs) * sizeof(T);
    ++g_stats.messages;
  }
  ++g_stats.reductions;
#endif
}

// Recursive doubling for latency-bound buffers: log2 R exchanges of the whole buffer instead of the
// ring's 2 (R - 1) messages. With p the largest power of two <= R, rank p + j first folds its
// values into rank j (v_j + v_{p+j}); then at each level the ranks r and r ^ m (m = 1, 2, 4, ...)
// both form (lower rank's sum) + (upper rank's sum), the same bits on both; then rank j hands the
// total back to rank p + j. The order depends only on R.
template <class T>
void tree_allreduce([[maybe_unused]] T* data, size_t n) {
  if (g_size == 1 || n == 0) return;
#ifdef EVN_HAVE_MPI
  const int R = g_size, r = g_rank;
  int p = 1;
  while (p * 2 <= R) p *= 2;
  const int extra = R - p;
  const MPI_Datatype dt = mpi_type<T>();
  const int cnt = static_cast<int>(n);
  std::vector<T> in(n);
  auto sent = [&] {
    g_stats.bytes_sent += n * sizeof(T);
    ++g_stats.messages;
  };
  if (r >= p) {  // fold in, wait for the total
    check(MPI_Send(data, cnt, dt, r - p, 2, MPI_COMM_WORLD), "MPI_Send (tree fold)");
    sent();
    check(MPI_Recv(data, cnt, dt, r - p, 3, MPI_COMM_WORLD, MPI_STATUS_IGNORE), "MPI_Recv (tree unfold)");
  } else {
    if (r < extra) {
      check(MPI_Recv(in.data(), cnt, dt, r + p, 2, MPI_COMM_WORLD, MPI_STATUS_IGNORE), "MPI_Recv (tree fold)");
      for (size_t i = 0; i < n; ++i) data[i] = data[i] + in[i];
    }
    for (int m = 1; m < p; m *= 2) {
      const int partner = r ^ m;
      check(MPI_Sendrecv(data, cnt, dt, partner, 4, in.data(), cnt, dt, partner, 4, MPI_COMM_WORLD, MPI_STATUS_IGNORE),
            "MPI_Sendrecv (tree level)");
      sent();
      if (r < partner)
        for (size_t i = 0; i < n; ++i) data[i] = data[i] + in[i];
      else
        for (size_t i = 0; i < n; ++i) data[i] = in[i] + data[i];
    }
    if (r < extra) {
      check(MPI_Send(data, cnt, dt, r + p, 3, MPI_COMM_WORLD), "MPI_Send (tree unfold)");
      sent();
    }
  }
  ++g_stats.reductions;
#endif
}

template <class T>
void allreduce(T* data, size_t n) {
  if (n * sizeof(T) <= kTreeAllreduceBytes) tree_allreduce(data, n);
  else ring_allreduce(data, n);
}

}  // namespace

bool compiled_with_mpi() {
#ifdef EVN_HAVE_MPI
  return true;
#else
  return false;
#endif
}

void init([[maybe_unused]] int* argc, [[maybe_unused]] char*** argv) {
  static bool done = false;
  if (done) return;
  done = true;
  const int announced = launcher_size();
  if (announced == 0) return;
#ifdef EVN_HAVE_MPI
  load_mpi();
  int provided = 0;
  check(MPI_Init_thread(argc, argv, MPI_THREAD_FUNNELED, &provided), "MPI_Init_thread");
  g_mpi = true;
  MPI_Comm_rank(MPI_COMM_WORLD, &g_rank);
  MPI_Comm_size(MPI_COMM_WORLD, &g_size);
  std::atexit(finalize);
#else
  if (announced > 1)
    fail("dist", "started by an MPI launcher with ", announced, " ranks, but this build has no MPI (install libopenmpi-dev "
         "and rebuild): every rank would act as the only one");
#endif
}

void finalize() {
#ifdef EVN_HAVE_MPI
  int fin = 0;
  if (g_mpi && MPI_Finalized(&fin) == MPI_SUCCESS && !fin) MPI_Finalize();
#endif
}

int rank() { return g_rank; }
int size() { return g_size; }

std::string describe() {
  return g_size == 1 ? std::string("single process") : "rank " + std::to_string(g_rank) + " of " + std::to_string(g_size);
}

void allreduce_sum(float* data, size_t n) { allreduce(data, n); }
void allreduce_sum(double* data, size_t n) { allreduce(data, n); }

void broadcast([[maybe_unused]] void* data, size_t bytes, int root) {
  if (root < 0 || root >= g_size) fail("dist::broadcast", "root ", root, " outside [0, ", g_size, ")");
  if (g_size == 1 || bytes == 0) return;
#ifdef EVN_HAVE_MPI
  auto* p = static_cast<char*>(data);
  constexpr size_t kMax = size_t{1} << 30;  // MPI counts are int
  for (size_t o = 0; o < bytes; o += kMax) {
    const int n = static_cast<int>(std::min(kMax, bytes - o));
    check(MPI_Bcast(p + o, n, MPI_BYTE, root, MPI_COMM_WORLD), "MPI_Bcast");
    if (g_rank == root) g_stats.bytes_sent += static_cast<uint64_t>(n);  // the payload; MPI's tree may relay it
    ++g_stats.messages;
  }
#endif
}

std::vector<std::string> gather_strings(const std::string& mine, int root) {
  if (root < 0 || root >= g_size) fail("dist::gather_strings", "root ", root, " outside [0, ", g_size, ")");
  if (g_size == 1) return {mine};
  std::vector<std::string> out;
#ifdef EVN_HAVE_MPI
  if (mine.size() > static_cast<size_t>(std::numeric_limits<int>::max()))
    fail("dist::gather_strings", "rank ", g_rank, "'s string has ", mine.size(), " bytes, more than MPI's int count");
  int n = static_cast<int>(mine.size());
  std::vector<int> sizes(g_rank == root ? static_cast<size_t>(g_size) : 0), offs;
  check(MPI_Gather(&n, 1, MPI_INT, sizes.data(), 1, MPI_INT, root, MPI_COMM_WORLD), "MPI_Gather");
  std::vector<char> all;
  if (g_rank == root) {
    int64_t total = 0;
    for (int v : sizes) offs.push_back(static_cast<int>(total)), total += v;
    if (total > std::numeric_limits<int>::max()) fail("dist::gather_strings", total, " bytes in all: more than MPI's int count");
    all.resize(static_cast<size_t>(total) + 1);
  }
  check(MPI_Gatherv(mine.data(), n, MPI_CHAR, all.data(), sizes.data(), offs.data(), MPI_CHAR, root, MPI_COMM_WORLD),
        "MPI_Gatherv");
  g_stats.bytes_sent += mine.size();
  ++g_stats.messages;
  if (g_rank == root)
    for (int r = 0; r < g_size; ++r) out.emplace_back(all.data() + offs[static_cast<size_t>(r)], static_cast<size_t>(sizes[static_cast<size_t>(r)]));
#endif
  return out;
}

void barrier() {
#ifdef EVN_HAVE_MPI
  if (g_size > 1) check(MPI_Barrier(MPI_COMM_WORLD), "MPI_Barrier");
#endif
}

void abort_all(int code) {
#ifdef EVN_HAVE_MPI
  if (g_mpi && g_size > 1) {
    std::fflush(stdout);
    std::fflush(stderr);
    MPI_Abort(MPI_COMM_WORLD, code);
  }
#endif
  std::exit(code);
}

CommStats comm_stats() { return g_stats; }
void reset_comm_stats() { g_stats = {}; }

}  // namespace evn::dist
