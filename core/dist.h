#pragma once
// Data-parallel communication between training processes launched by `mpirun -n R` (or Slurm's
// `srun`) over Open MPI: one process per rank, each with its own threads. Without MPI in the build,
// or in a process not started by a launcher, the world is one rank and every call returns at once
// (the data unchanged), so every command behaves as a plain process.
// Reductions are deterministic, written here on MPI's point-to-point calls so that the summation
// order per element depends only on the rank count (not on timing or on the library's choice of
// algorithm): a ring reduce-scatter then all-gather for large buffers (bandwidth-optimal: each
// rank sends 2 (R - 1) / R of the buffer), recursive doubling for buffers up to
// kTreeAllreduceBytes (latency-bound ones, BatchNorm's statistics: log2 R steps instead of
// 2 (R - 1)). A run with R ranks repeats bit for bit, and every rank ends with the same bits.
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace evn::dist {

inline constexpr size_t kTreeAllreduceBytes = 16384;

// Once, first thing in main: initialises MPI (funneled threads: only the main thread
// communicates) when a launcher started this process, else nothing. Safe to call twice.
void init(int* argc, char*** argv);
// At exit (registered by init): MPI_Finalize when initialised.
void finalize();

bool compiled_with_mpi();
int rank();  // 0 .. size() - 1
int size();  // 1 without a launcher
inline bool is_root() { return rank() == 0; }
// "rank 1 of 4" or "single process": for logs and progress lines.
std::string describe();

// In place, every rank: data[i] = sum over ranks of data[i], summed in the ring's fixed order.
void allreduce_sum(float* data, size_t n);
void allreduce_sum(double* data, size_t n);
// root's bytes to every rank.
void broadcast(void* data, size_t bytes, int root = 0);
void barrier();
// Every rank's string, in rank order, on root (an empty vector on the other ranks).
std::vector<std::string> gather_strings(const std::string& mine, int root = 0);
// Ends every rank (MPI_Abort) after an error on one: the others would wait forever.
[[noreturn]] void abort_all(int code);

// Payload this rank handed to MPI since the last reset: the ring's sends exactly (the volume the
// scaling model predicts), a broadcast's bytes once on its root.
struct CommStats {
  uint64_t bytes_sent = 0, messages = 0, reductions = 0;
};
CommStats comm_stats();
void reset_comm_stats();

}  // namespace evn::dist
