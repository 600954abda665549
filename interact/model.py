"""InteRACT: a transformer that forecasts a person's motion conditioned on the partner's future action.

Read top to bottom: config, fixed DCT matrices, attention blocks, the model. Shapes in comments use
B = batch, K = candidates (planned partner actions), T = 15 history frames, F = 15 forecast frames,
D = d_model.

The model builds on the Multi-Range Transformer: a *local* encoder over the person's own frame-to-frame
displacements, a *global* encoder over both agents' histories, and a decoder that reads the two
encodings. InteRACT's change is the decoder's query: the other agent's pose one second ahead (for a
robot, its planned end-effector keypoints). The decoder has cross-attention and feed-forward layers
only, no self-attention, so every query token is decoded independently. That is what lets one forward
pass answer K candidate robot actions: the candidates ride the decoder's query axis, the encoders run
once per scene.

Variants, all from one class:
- ``interact``: both histories, the other agent's future pose as the query;
- ``marginal``: the person's own history only, a learned constant query;
- ``marginal_hist``: both histories, a learned constant query.
("Only FineTuned" is ``marginal`` trained without pre-training: a training choice, not a model.)

The forecast is a residual on the last observed pose: the decoder's motion, scaled by a learned gate
in (0, 1) per forecast (how sure the model is that the person moves as it thinks), with ``revert`` plus
a learned share in (0, 1) of the way back to the person's mean pose over the history, and by ``shrink``,
one fixed factor per forecast frame fitted on recorded motion after training (``calibrate_shrink``;
1 until then). With every factor 0 the model is "the person stays where they are", so the fit can
only pick a forecast at least as good as holding the last pose on the recordings it is fitted on.

Every normalisation lives inside ``forward``: the scene is offset by the person's last observed pose
and turned about the vertical to the person's facing (``heading``, a change from the paper's model),
transformed, and turned and offset back, so callers (and the exported ONNX graph) work in world
coordinates only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from interact import contract as C

VARIANTS = ("interact", "marginal", "marginal_hist")
PARTNERS = ("human", "robot")


@dataclass
class ModelConfig:
    variant: str = "interact"
    d_model: int = 128
    d_inner: int = 1024
    n_layers: int = 3
    n_heads: int = 8
    d_k: int = 64
    d_v: int = 64
    dropout: float = 0.2
    attn_dropout: float = 0.1
    heading: bool = True  # turn each scene to the person's facing before encoding (see InteRACT.frame)
    gate: bool = True  # scale each forecast's motion by a learned gate in (0, 1) (see InteRACT.decode)
    revert: bool = False  # add a learned share of the way back to the history's mean pose (InteRACT.decode)
    history: int = C.HISTORY_FRAMES
    horizon: int = C.HORIZON_FRAMES

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")

    @property
    def uses_partner_history(self) -> bool:
        return self.variant in ("interact", "marginal_hist")

    @property
    def uses_candidates(self) -> bool:
        return self.variant == "interact"

    def to_dict(self) -> dict:
        """The settings; ``revert`` only where it is on, so configs and cards from before it stay equal."""
        out = asdict(self)
        if not out["revert"]:
            del out["revert"]
        return out


# ----------------------------------------------------------------------------------------------
# Fixed transforms

def dct_matrix(n: int) -> torch.Tensor:
    """Orthonormal DCT-II matrix [n, n]: ``coeffs = M @ x`` along time, ``x = M.T @ coeffs``.

    The paper (after Mao et al. 2019) transforms along *time*, which is what this project does. The
    authors' published code applies its DCT along the last axis of a [T, features] array, i.e. across
    the 27 joint coordinates rather than across frames. Both are fixed orthonormal matrices, so
    either exports to ONNX as a plain matrix product (no FFT) and is exactly invertible.
    """
    k = torch.arange(n, dtype=torch.float64)[:, None]
    t = torch.arange(n, dtype=torch.float64)[None, :]
    m = torch.cos(math.pi * (2 * t + 1) * k / (2 * n)) * math.sqrt(2.0 / n)
    m[0] /= math.sqrt(2.0)
    return m.float()


def sinusoid_table(n: int, d: int) -> torch.Tensor:
    """Sinusoidal positional encodings [n, d] (Vaswani et al.)."""
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    i = torch.arange(d, dtype=torch.float64)[None, :]
    angle = pos / torch.pow(10000.0, 2 * torch.div(i, 2, rounding_mode="floor") / d)
    table = torch.where(i % 2 == 0, torch.sin(angle), torch.cos(angle))
    return table.float()


# ----------------------------------------------------------------------------------------------
# Blocks (post-LayerNorm residuals, as in the original Transformer and MRT)

class MultiHeadAttention(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.h, self.d_k, self.d_v = cfg.n_heads, cfg.d_k, cfg.d_v
        self.w_q = nn.Linear(cfg.d_model, cfg.n_heads * cfg.d_k, bias=False)
        self.w_k = nn.Linear(cfg.d_model, cfg.n_heads * cfg.d_k, bias=False)
        self.w_v = nn.Linear(cfg.d_model, cfg.n_heads * cfg.d_v, bias=False)
        self.fc = nn.Linear(cfg.n_heads * cfg.d_v, cfg.d_model, bias=False)
        self.attn_drop = nn.Dropout(cfg.attn_dropout)
        self.drop = nn.Dropout(cfg.dropout)
        self.norm = nn.LayerNorm(cfg.d_model, eps=1e-6)

    def forward(self, q: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        # q [B, Lq, D], kv [B, Lk, D] -> [B, Lq, D]
        B, Lq, _ = q.shape
        Lk = kv.shape[1]
        Q = self.w_q(q).view(B, Lq, self.h, self.d_k).transpose(1, 2)  # [B, h, Lq, d_k]
        K = self.w_k(kv).view(B, Lk, self.h, self.d_k).transpose(1, 2)  # [B, h, Lk, d_k]
        V = self.w_v(kv).view(B, Lk, self.h, self.d_v).transpose(1, 2)  # [B, h, Lk, d_v]
        att = (Q @ K.transpose(-2, -1)) / math.sqrt(self.d_k)  # [B, h, Lq, Lk]
        att = self.attn_drop(F.softmax(att, dim=-1))
        out = (att @ V).transpose(1, 2).reshape(B, Lq, self.h * self.d_v)  # [B, Lq, h*d_v]
        return self.norm(q + self.drop(self.fc(out)))


class FeedForward(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.w_1 = nn.Linear(cfg.d_model, cfg.d_inner)
        self.w_2 = nn.Linear(cfg.d_inner, cfg.d_model)
        self.drop = nn.Dropout(cfg.dropout)
        self.norm = nn.LayerNorm(cfg.d_model, eps=1e-6)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.drop(self.w_2(F.relu(self.w_1(x)))))


class EncoderLayer(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.attn = MultiHeadAttention(cfg)
        self.ff = FeedForward(cfg)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.ff(self.attn(x, x))


class DecoderLayer(nn.Module):
    """Cross-attention and feed-forward only: queries never see each other."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cross = MultiHeadAttention(cfg)
        self.ff = FeedForward(cfg)

    def forward(self, q: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        return self.ff(self.cross(q, memory))


# ----------------------------------------------------------------------------------------------
# The model

class InteRACT(nn.Module):
    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        D, T, Fh = cfg.d_model, cfg.history, cfg.horizon
        self.register_buffer("dct_hist", dct_matrix(T), persistent=False)  # [T, T]
        self.register_buffer("dct_disp", dct_matrix(T - 1), persistent=False)  # [T-1, T-1]
        self.register_buffer("idct_future", dct_matrix(Fh).T.contiguous(), persistent=False)  # [F, F]
        self.register_buffer("pos", sinusoid_table(T, D), persistent=False)  # [T, D]

        # input layers: the person, and the other agent (one layer for a human partner, one for a robot)
        self.embed_local = nn.Linear(C.HUMAN_DIM, D)
        self.embed_human = nn.Linear(C.HUMAN_DIM, D)
        self.embed_other = nn.ModuleDict({p: nn.Linear(C.OTHER_DIM, D) for p in PARTNERS})
        self.embed_query = nn.ModuleDict({p: nn.Linear(C.OTHER_DIM, D) for p in PARTNERS})
        self.drop = nn.Dropout(cfg.dropout)

        self.local_encoder = nn.ModuleList(EncoderLayer(cfg) for _ in range(cfg.n_layers))
        self.global_encoder = nn.ModuleList(EncoderLayer(cfg) for _ in range(cfg.n_layers))
        self.decoder = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.n_layers))

        # output head: one token -> F tokens -> F frames of joint velocities (DCT coefficients, m/s)
        self.head_in = nn.Linear(D, D)
        self.head_time = nn.Linear(1, Fh)
        self.head_out = nn.Linear(D, C.HUMAN_DIM)
        # start from "the person stays where they are" (zero displacements), a strong baseline,
        # instead of random metre-sized motions that the cumulative sum would amplify
        nn.init.zeros_(self.head_out.weight)
        nn.init.zeros_(self.head_out.bias)
        if cfg.gate:
            self.gate = nn.Linear(D, 1)
            nn.init.zeros_(self.gate.weight)
            nn.init.constant_(self.gate.bias, 2.0)  # starts open (0.88): the motion head learns first
        if cfg.revert:
            # how far each forecast goes back toward the person's mean pose over the history, in (0, 1)
            self.revert = nn.Linear(D, 1)
            nn.init.zeros_(self.revert.weight)
            nn.init.constant_(self.revert.bias, -2.0)  # starts nearly shut (0.12): "carry on" stays possible
            self.register_buffer("revert_ramp", torch.arange(1, Fh + 1, dtype=torch.float32) / Fh, persistent=False)
        # per forecast frame, how much of the decoded motion to keep: fitted on recorded motion
        self.register_buffer("shrink", torch.ones(Fh))  # [F]

    # -- embeddings, exposed for the alignment loss --------------------------------------------
    def embed_history(self, other: torch.Tensor, partner: str) -> torch.Tensor:
        """Embed an other-agent history [..., 6] (already offset) with the partner's layer."""
        return self.embed_other[partner](other)

    def embed_future(self, action: torch.Tensor, partner: str) -> torch.Tensor:
        """Embed an other-agent future action [..., 6] (already offset) with the partner's layer."""
        return self.embed_query[partner](action)

    def offsets(self, human_history: torch.Tensor):
        """The scene's origin: the person's last pose [B,1,27] and its two hands [B,1,6]."""
        last = human_history[:, -1]  # [B, 9, 3]
        hands = last[:, list(C.PARTNER_JOINT_INDICES)]  # [B, 2, 3]
        return last.reshape(-1, 1, C.HUMAN_DIM), hands.reshape(-1, 1, C.OTHER_DIM)

    def frame(self, human_history: torch.Tensor) -> torch.Tensor:
        """The rotation [B, 3, 3] about the vertical that turns the person to face one fixed way.

        Heading comes from the last observed shoulder line (left minus right, in the ground plane).
        People do the same things facing north or east; without this the model would have to learn
        every heading from data. With ``heading`` off (the paper's model), the identity.
        """
        B = human_history.shape[0]
        if not self.cfg.heading:
            return torch.eye(3, dtype=human_history.dtype, device=human_history.device).expand(B, 3, 3)
        last = human_history[:, -1]  # [B, 9, 3]
        d = last[:, 1, :2] - last[:, 2, :2]  # [B, 2], LShoulderBack - RShoulderBack
        n = d.norm(dim=-1)
        ok = n > 1e-6
        c = torch.where(ok, d[:, 0] / n.clamp_min(1e-6), torch.ones_like(n))
        s = torch.where(ok, d[:, 1] / n.clamp_min(1e-6), torch.zeros_like(n))
        zero, one = torch.zeros_like(c), torch.ones_like(c)
        # rows: the shoulder line maps to +y (left), so the person faces +x
        rows = [torch.stack([s, -c, zero], -1), torch.stack([c, s, zero], -1), torch.stack([zero, zero, one], -1)]
        return torch.stack(rows, 1)  # [B, 3, 3]

    @staticmethod
    def turn(x: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """Apply R [B, 3, 3] to every point of x [B, ..., 3*n] (xyz triples on the last axis)."""
        shape = x.shape
        return (x.reshape(shape[0], -1, 3) @ R.transpose(1, 2)).reshape(shape)

    def encode(self, human_history, other_history, partner: str = "robot") -> torch.Tensor:
        """Encode one scene: the memory the decoder reads, [B, (T-1) + T (+ T), D]."""
        cfg = self.cfg
        B, T = human_history.shape[:2]
        h_off, o_off = self.offsets(human_history)
        R = self.frame(human_history)  # [B, 3, 3]
        h = self.turn(human_history.reshape(B, T, C.HUMAN_DIM) - h_off, R)  # [B, T, 27]
        vel = (h[:, 1:] - h[:, :-1]) * C.RATE_HZ  # [B, T-1, 27], m/s: O(1) next to the positions

        # local encoder: the person's frame-to-frame motion, DCT along time
        x = self.embed_local(self.dct_disp @ vel) + self.pos[: T - 1]  # [B, T-1, D]
        x = self.drop(x)
        for layer in self.local_encoder:
            x = layer(x)

        # global encoder: both agents' poses, DCT along time, positions restart per agent, and a
        # distance term exp(-||x_t - x_last||) that tells each token how far it is from "now"
        # (x_last is zero after the offset, so the term is exp(-||x_t||))
        g = self.embed_human(self.dct_hist @ h) + self.pos[:T]  # [B, T, D]
        g = g + torch.exp(-h.norm(dim=-1, keepdim=True))
        tokens = [g]
        if cfg.uses_partner_history:
            o = self.turn(other_history.reshape(B, T, C.OTHER_DIM) - o_off, R)  # [B, T, 6]
            go = self.embed_history(self.dct_hist @ o, partner) + self.pos[:T]  # [B, T, D]
            o_last = o[:, -1:]
            go = go + torch.exp(-(o - o_last).norm(dim=-1, keepdim=True))
            tokens.append(go)
        y = self.drop(torch.cat(tokens, dim=1))  # [B, T or 2T, D]
        for layer in self.global_encoder:
            y = layer(y)
        return torch.cat([x, y], dim=1)  # [B, L, D]

    def decode(self, memory, human_history, candidates, partner: str = "robot") -> torch.Tensor:
        """Decode one forecast per query token: [B, K, F, 9, 3] in world coordinates."""
        B = human_history.shape[0]
        h_off, o_off = self.offsets(human_history)
        R = self.frame(human_history)  # [B, 3, 3]
        if self.cfg.uses_candidates:
            K = candidates.shape[1]
            a = self.turn(candidates.reshape(B, K, C.OTHER_DIM) - o_off, R)  # [B, K, 6]
        else:
            a = torch.zeros(B, 1, C.OTHER_DIM, dtype=memory.dtype, device=memory.device)
        q = self.embed_future(a, partner)  # [B, K, D]
        for layer in self.decoder:
            q = layer(q, memory)
        z = self.head_in(q)  # [B, K, D]
        z = self.head_time(z.unsqueeze(-1)).transpose(-1, -2)  # [B, K, F, D]
        coeffs = self.head_out(z)  # [B, K, F, 27], DCT coefficients of per-frame velocities (m/s)
        disp = (self.idct_future @ coeffs) / C.RATE_HZ  # [B, K, F, 27], metres per frame
        disp = self.turn(disp, R.transpose(1, 2))  # back to the world's heading
        motion = torch.cumsum(disp, dim=2)  # [B, K, F, 27], relative to the last pose
        if self.cfg.gate:
            motion = motion * torch.sigmoid(self.gate(q)).unsqueeze(-1)  # [B, K, 1, 1] gate
        if self.cfg.revert:
            # people near a robot reach and come back (accuracy.md: the next second's hand travel runs
            # against the last second's in the CoMaD recording and in generated H-R scenes, along it in
            # the mocap clips), so the way back is one learned number per forecast, not a learned path
            back = (human_history.mean(dim=1) - human_history[:, -1]).reshape(B, 1, 1, C.HUMAN_DIM)  # [B, 1, 1, 27]
            share = torch.sigmoid(self.revert(q)).unsqueeze(-1)  # [B, K, 1, 1]
            motion = motion + share * self.revert_ramp[:, None] * back  # reaches the full share at 1 s
        motion = motion * self.shrink[:, None]  # [F, 1]
        future = motion + h_off.unsqueeze(1)  # [B, K, F, 27]
        return future.reshape(B, -1, self.cfg.horizon, C.N_JOINTS, 3)

    def forward(self, human_history, other_history, candidates, partner: str = "robot"):
        """human_history [B,T,9,3], other_history [B,T,2,3], candidates [B,K,2,3] -> [B,K,F,9,3].

        Marginal variants ignore the candidates and return the same forecast K times.
        """
        memory = self.encode(human_history, other_history, partner)
        future = self.decode(memory, human_history, candidates, partner)
        if not self.cfg.uses_candidates:
            future = future.expand(-1, candidates.shape[1], -1, -1, -1)
        return future
