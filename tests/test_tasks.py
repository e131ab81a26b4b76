import torch

from mwmr_torch import HarmonicReference, Mecanum3, RegulationTask, TrackingTask, VL2010Plant

PAPER_REF = ([0.5, 1.0, 1.0], [2.0, 1.0, 0.5], [0.0, 0.0, 0.0])


def test_reference_matches_errata_and_its_ode():
    ref = HarmonicReference(*PAPER_REF)
    torch.testing.assert_close(ref.initial_state(), torch.tensor([0.5, 1.0, 1.0, 0.0, 0.0, 0.0]))
    t = torch.linspace(0, 20, 41)
    xr = ref.at(t)
    torch.testing.assert_close(xr[:, 0], 0.5 * torch.cos(2 * t))
    torch.testing.assert_close(xr[:, 2], torch.cos(0.5 * t))
    h = 1e-6
    torch.testing.assert_close((ref.at(t + h) - ref.at(t - h)) / (2 * h), ref.h(xr), rtol=1e-6, atol=1e-8)


def test_steady_state_control_makes_reference_a_trajectory():
    """f(x_r) + g(x_r) τ_r = h_r(x_r) (11): g is invertible on the velocity block."""
    plant = Mecanum3()
    task = TrackingTask(plant, HarmonicReference(*PAPER_REF))
    xr = task.reference.at(torch.linspace(0, 10, 7))
    tau_r = task.steady_state_control(xr)
    lhs = plant.f(xr) + (plant.g(xr) @ tau_r.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(lhs, task.reference.h(xr))


def test_augmented_system_12_13():
    plant = Mecanum3()
    task = TrackingTask(plant, HarmonicReference(*PAPER_REF))
    torch.manual_seed(0)
    e, xr = torch.randn(4, 6), task.reference.at(torch.rand(4) * 10)
    z = task.z(e + xr, xr)
    torch.testing.assert_close(z[:, :6], e)
    F, G, tau_r = task.model(z)
    u = torch.randn(4, 3)
    # ż = F + G u must equal (ẋ − ẋ_r, ẋ_r) for τ = u + τ_r on the nominal plant
    xdot = plant.dynamics(e + xr, u + tau_r)
    zdot = F + (G @ u.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(zdot, torch.cat((xdot - task.reference.h(xr), task.reference.h(xr)), -1))
    assert G[:, 6:].abs().max() == 0
    # e = 0 is an equilibrium of the error dynamics with u = 0
    F0, _, _ = task.model(task.z(xr, xr))
    assert F0[:, :6].abs().max() < 1e-12


def test_regulation_task():
    task = RegulationTask(VL2010Plant())
    x = torch.randn(3, 2)
    F, G, ff = task.model(task.z(x, x[:, :0]))
    torch.testing.assert_close(F, task.plant.f(x))
    assert ff.abs().max() == 0 and G.shape == (3, 2, 1)
