"""Loss_m (paper Eq. 11) and Loss_g (Eq. 12). Ground truth: index >= 0 matched, -1 unmatched, -2 ignored."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last dim where mask is True; 0 where nothing is selected. [B, M] -> [B]."""
    mask = mask.to(values)
    return (values * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)


def match_loss(log_assignment: torch.Tensor, gt0: torch.Tensor, gt1: torch.Tensor) -> torch.Tensor:
    """-mean log P[i, j] over GT matches - mean log P[i, dustbin] over I - mean log P[dustbin, j] over J.

    log_assignment [B, M+1, N+1]; gt0 [B, M], gt1 [B, N] -> [B].
    """
    M, N = gt0.shape[1], gt1.shape[1]
    positive = gt0 >= 0
    lp = log_assignment[:, :M, :N].gather(2, gt0.clamp(min=0)[..., None]).squeeze(-1) if N > 0 else log_assignment[:, :M, 0] * 0
    nll_pos = -_masked_mean(lp, positive)
    nll_neg0 = -_masked_mean(log_assignment[:, :M, N], gt0 == -1)
    nll_neg1 = -_masked_mean(log_assignment[:, M, :N], gt1 == -1)
    return nll_pos + nll_neg0 + nll_neg1


def group_loss(log_groups0: torch.Tensor, log_groups1: torch.Tensor, gt0: torch.Tensor, gt1: torch.Tensor) -> torch.Tensor:
    """Matched points belong to group 0 (overlap), unmatched points to group 1, in both images.

    log_groups [B, M, k] log assignment probabilities -> [B].
    """
    positive0, positive1 = gt0 >= 0, gt1 >= 0
    n_pos = positive0.sum(-1).clamp(min=1).to(log_groups0)
    pos = -((log_groups0[..., 0] * positive0).sum(-1) + (log_groups1[..., 0] * positive1).sum(-1)) / n_pos
    neg0 = -_masked_mean(log_groups0[..., 1], gt0 == -1)
    neg1 = -_masked_mean(log_groups1[..., 1], gt1 == -1)
    return pos + neg0 + neg1


def _sparse_kl(log_student: torch.Tensor, idx: torch.Tensor, log_teacher: torch.Tensor) -> torch.Tensor:
    """Per-row KL(teacher || student) on the teacher's stored support (top-k entries + dustbin, renormalised).

    log_student [B, R, C+1] (dustbin last); idx [B, R, k] (-1: no entry); log_teacher [B, R, k+1] -> [B, R]
    (0 for rows without any entry)."""
    C = log_student.shape[-1] - 1
    has = torch.cat([idx >= 0, idx.new_ones(idx.shape[:-1] + (1,), dtype=torch.bool)], -1)
    cols = torch.cat([idx.clamp(min=0), idx.new_full(idx.shape[:-1] + (1,), C)], -1)
    lt = log_teacher.masked_fill(~has, -float("inf"))
    lt = lt - torch.logsumexp(lt, -1, keepdim=True)
    pt = lt.exp()
    ls = log_student.gather(-1, cols)
    kl = (pt * (lt.masked_fill(~has, 0.0) - ls.masked_fill(~has, 0.0))).sum(-1)
    return kl * (idx >= 0).any(-1)


def distillation_loss(log_assignment: torch.Tensor, data: dict) -> torch.Tensor:
    """Mean KL(teacher || SAM) over the rows of image 0 and the columns of image 1 that have teacher
    targets (sam.data.teacher layout: teacher_idx0/1, teacher_logp0/1). log_assignment [B, M+1, N+1] -> [B]."""
    M, N = log_assignment.shape[1] - 1, log_assignment.shape[2] - 1
    rows = _sparse_kl(log_assignment[:, :M, :], data["teacher_idx0"], data["teacher_logp0"])
    cols = _sparse_kl(log_assignment[:, :, :N].transpose(1, 2), data["teacher_idx1"], data["teacher_logp1"])
    n0 = (data["teacher_idx0"] >= 0).any(-1).sum(-1).clamp(min=1)
    n1 = (data["teacher_idx1"] >= 0).any(-1).sum(-1).clamp(min=1)
    return rows.sum(-1) / n0 + cols.sum(-1) / n1


def token_confidence_loss(logits0: torch.Tensor, logits1: torch.Tensor, log_p_layer: torch.Tensor,
                          log_p_final: torch.Tensor, valid0: torch.Tensor, valid1: torch.Tensor) -> torch.Tensor:
    """LightGlue's: a keypoint is confident after a layer when that layer's assignment already gives it the final
    one (row or column argmax, dustbin included). BCE of the confidence logits [B, M] / [B, N] (of detached
    tokens) against it, mean over the valid keypoints [B, M] / [B, N] bool of each image, the two averaged -> [B]."""
    M, N = logits0.shape[1], logits1.shape[1]
    same0 = log_p_layer[:, :M, :].argmax(-1) == log_p_final[:, :M, :].argmax(-1)
    same1 = log_p_layer[:, :, :N].argmax(1) == log_p_final[:, :, :N].argmax(1)
    bce0 = F.binary_cross_entropy_with_logits(logits0, same0.to(logits0), reduction="none")
    bce1 = F.binary_cross_entropy_with_logits(logits1, same1.to(logits1), reduction="none")
    return (_masked_mean(bce0, valid0) + _masked_mean(bce1, valid1)) / 2


def matchability_loss(logits0: torch.Tensor, logits1: torch.Tensor, matches0: torch.Tensor, matches1: torch.Tensor,
                      valid0: torch.Tensor, valid1: torch.Tensor) -> torch.Tensor:
    """Matchability for point pruning: whether the final output matches the keypoint (matches0 [B, M] >= 0), so
    that pruning a keypoint the head calls unmatchable does not change the result. BCE of the logits, as
    token_confidence_loss -> [B]."""
    bce0 = F.binary_cross_entropy_with_logits(logits0, (matches0 >= 0).to(logits0), reduction="none")
    bce1 = F.binary_cross_entropy_with_logits(logits1, (matches1 >= 0).to(logits1), reduction="none")
    return (_masked_mean(bce0, valid0) + _masked_mean(bce1, valid1)) / 2
