"""The model's promises: shapes, independent candidates, marginal variants, world-frame equivariance."""

import pytest

torch = pytest.importorskip("torch")

from interact import contract as C  # noqa: E402
from interact.model import InteRACT, ModelConfig, dct_matrix  # noqa: E402

SMALL = dict(d_model=32, d_inner=64, n_layers=2, n_heads=2, d_k=16, d_v=16)


def model(**kw):
    """A small model whose output head is randomised (a fresh one forecasts zero velocity)."""
    m = InteRACT(ModelConfig(**{**SMALL, **kw}))
    torch.nn.init.normal_(m.head_out.weight, std=0.02)
    return m.eval()


def scene(B=2, K=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    human = torch.randn(B, 15, 9, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 1.2])
    robot = torch.randn(B, 15, 2, 3, generator=g) * 0.3 + torch.tensor([0.6, 0.0, 1.0])
    cands = torch.randn(B, K, 2, 3, generator=g) * 0.3 + torch.tensor([0.6, 0.0, 1.0])
    return human, robot, cands


@pytest.mark.parametrize("variant", ["interact", "marginal", "marginal_hist"])
def test_shapes(variant):
    m = model(variant=variant)
    h, r, c = scene(B=3, K=4)
    with torch.no_grad():
        y = m(h, r, c)
    assert y.shape == (3, 4, C.HORIZON_FRAMES, C.N_JOINTS, 3)
    assert torch.isfinite(y).all()


def test_candidates_are_independent():
    """Forecast k depends on candidate k only: the decoder has no self-attention."""
    m = model()
    h, r, c = scene(K=6)
    with torch.no_grad():
        y = m(h, r, c)
        c2 = c.clone()
        c2[:, 1:] = torch.randn_like(c2[:, 1:])  # change every other candidate
        y2 = m(h, r, c2)
        alone = m(h, r, c[:, :1])
    assert torch.allclose(y[:, 0], y2[:, 0], atol=1e-5)
    assert torch.allclose(y[:, 0], alone[:, 0], atol=1e-5)
    assert not torch.allclose(y[:, 1], y2[:, 1], atol=1e-4)  # and candidates do matter


@pytest.mark.parametrize("variant", ["marginal", "marginal_hist"])
def test_marginal_ignores_candidates(variant):
    m = model(variant=variant)
    h, r, c = scene(K=4)
    with torch.no_grad():
        y = m(h, r, c)
    assert torch.equal(y[:, 0], y[:, 3])


def test_marginal_ignores_partner_history():
    m = model(variant="marginal")
    h, r, c = scene()
    with torch.no_grad():
        assert torch.equal(m(h, r, c), m(h, r + 1.0, c))


def test_translation_equivariance():
    """All normalisation is inside: moving the whole scene moves the forecast by the same amount."""
    m = model()
    h, r, c = scene()
    shift = torch.tensor([1.5, -0.7, 0.3])
    with torch.no_grad():
        y = m(h, r, c)
        y_shift = m(h + shift, r + shift, c + shift)
    assert torch.allclose(y + shift, y_shift, atol=1e-4)


def _turn(x, theta):
    c, s = torch.cos(torch.tensor(theta)), torch.sin(torch.tensor(theta))
    R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return x @ R.T


@pytest.mark.parametrize("variant", ["interact", "marginal", "marginal_hist"])
def test_heading_equivariance(variant):
    """Turning the whole scene about the vertical turns the forecast with it: the person's facing is
    normalised inside, so no heading has to be learned from data."""
    m = model(variant=variant)
    h, r, c = scene()
    with torch.no_grad():
        y = m(h, r, c)
        for theta in (0.4, 2.0, -2.9):
            y_turned = m(_turn(h, theta), _turn(r, theta), _turn(c, theta))
            assert torch.allclose(_turn(y, theta), y_turned, atol=1e-4)


def test_heading_off_is_the_papers_model():
    """With ``heading`` off the forecast depends on the world's heading (the published model)."""
    m = model(heading=False)
    h, r, c = scene()
    with torch.no_grad():
        y = m(h, r, c)
        y_turned = m(_turn(h, 1.0), _turn(r, 1.0), _turn(c, 1.0))
    assert not torch.allclose(_turn(y, 1.0), y_turned, atol=1e-3)


def test_untrained_model_forecasts_zero_velocity():
    """Outputs are displacements summed from the last observed pose; they start at zero."""
    m = InteRACT(ModelConfig(**SMALL)).eval()
    h, r, c = scene()
    with torch.no_grad():
        y = m(h, r, c)
    assert torch.allclose(y, h[:, -1:].unsqueeze(1).expand_as(y), atol=1e-6)


def test_dct_is_orthonormal():
    d = dct_matrix(15)
    assert torch.allclose(d @ d.T, torch.eye(15), atol=1e-5)


def test_partner_layers_are_separate():
    m = model()
    h, r, c = scene()
    with torch.no_grad():
        assert not torch.allclose(m(h, r, c, partner="robot"), m(h, r, c, partner="human"))


def test_revert_adds_its_share_of_the_way_back_to_the_history_mean_and_keeps_the_equivariances():
    m = InteRACT(ModelConfig(**SMALL, revert=True)).eval()  # motion head at zero: only the way back is left
    h, r, c = scene()
    with torch.no_grad():
        y = m(h, r, c)
        share = torch.sigmoid(torch.tensor(-2.0))  # the share it starts with
        back = (h.mean(dim=1) - h[:, -1])[:, None, None]  # [B, 1, 1, 9, 3]
        ramp = (torch.arange(1, 16) / 15.0)[None, None, :, None, None]
        assert torch.allclose(y, h[:, -1][:, None, None] + share * ramp * back, atol=1e-5)
        m.shrink.zero_()  # the fitted factors scale the way back too: all zero is "the person stays"
        assert torch.allclose(m(h, r, c), h[:, -1][:, None, None].expand_as(y), atol=1e-6)
    m = model(revert=True)
    torch.nn.init.normal_(m.revert.weight, std=0.5)
    with torch.no_grad():
        y = m(h, r, c)
        shift = torch.tensor([1.5, -0.7, 0.3])
        assert torch.allclose(y + shift, m(h + shift, r + shift, c + shift), atol=1e-4)
        assert torch.allclose(_turn(y, 0.4), m(_turn(h, 0.4), _turn(r, 0.4), _turn(c, 0.4)), atol=1e-4)
