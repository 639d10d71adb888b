#pragma once
// Stage-1 pretraining objectives (METHOD.md A5, B 3.2-3.4), on the event branch (student) against
// the frozen SuperPoint teacher, restricted to cells with events. Layouts: NCHW at 1/8 resolution,
// cell (i, j) of an [.., Hc, Wc] map is flat index i * Wc + j. The teacher's tensors are constants.
// Templated on the scalar so the tests gradcheck them in double.
#include "autograd/ops.h"
#include "autograd/var.h"

namespace evn::train {

// Cell mask [B, 1, Hc, Wc] (1 where the 8x8 cell holds an event pixel) of a pixel mask [B, 1, H, W]
// (H, W multiples of 8; padded pixels must be 0).
template <class T> TensorT<T> event_cell_mask(const TensorT<T>& pixel_mask);

// Latent L2 (B 3.4): mean over masked cells x channels of (student - teacher)^2. features
// [B, 128, Hc, Wc] (the student through the optional adapter; the teacher's relu(conv4b)).
template <class T>
ag::VarT<T> latent_l2_loss(const ag::VarT<T>& student, const TensorT<T>& teacher, const TensorT<T>& cell_mask);

// Local score-distribution KL (B 3.2): tau^2 sum_cells m KL(softmax(z_t / tau) || softmax(z_s / tau))
// / max(1, sum m) over the 65 channels, dustbin included; log-sum-exp stable.
template <class T>
ag::VarT<T> score_kl_loss(const ag::VarT<T>& student_logits, const TensorT<T>& teacher_logits,
                          const TensorT<T>& cell_mask, double tau = 1.0);

// Contrastive hinge (A5, B 3.3) on L2-normalised descriptors [B, D, Hc, Wc]: per masked cell i,
// 1 - s(d_i, t_i) + max(0, s_neg - margin), s = cosine similarity and s_neg the hardest negative:
// the largest s(d_i, t_j) or s(d_j, t_i) over masked cells j more than `radius` cells away
// (Chebyshev). Mean over masked cells (a cell without any negative contributes its positive term).
template <class T>
ag::VarT<T> descriptor_hinge_loss(const ag::VarT<T>& student_desc, const TensorT<T>& teacher_desc,
                                  const TensorT<T>& cell_mask, double margin = 0.2, int radius = 1);

// EI-Nexus' stage-1 regression losses (B 3.1), the ablation's alternative to KL + hinge. Both take
// the pixel mask [B, 1, H, W] (1 on event pixels), H = 8 Hc, W = 8 Wc.
// Score MSE: mean over event pixels of (s_s - s_t)^2, s the full-resolution score map (65-way
// softmax, dustbin dropped, depth-to-space 8).
template <class T>
ag::VarT<T> score_mse_loss(const ag::VarT<T>& student_logits, const TensorT<T>& teacher_logits,
                           const TensorT<T>& pixel_mask);
// Descriptor MAE: mean over event pixels x channels of |D_s - D_t|, D the raw descriptors
// bilinearly upsampled x8 (align_corners = False, edges clamped, as torchvision's resize) and
// L2-normalised per pixel. max_pixels > 0 takes an even subsample of at most that many event
// pixels per image (the full-resolution maps of a batch of 32 would not fit); 0 takes all.
template <class T>
ag::VarT<T> descriptor_mae_loss(const ag::VarT<T>& student_desc, const TensorT<T>& teacher_desc,
                                const TensorT<T>& pixel_mask, int64_t max_pixels = 0);

}  // namespace evn::train
