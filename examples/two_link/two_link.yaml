# The two-link manipulator of [29] (Kamalapurkar et al., Automatica 2015) as a plugin:
# plant, reference, basis and probing from two_link.py beside this file; the laws are the
# built-in (29) critic and the [29] actor Ŵ̇a = −ηa1(Ŵa − Ŵc) − ηa2Ŵa (ηa = 0 in (34)).
# Gains, initial state and weights, Q, R and the 30-s probing are the lab's; the tolerances are
# tighter than its ode23 (1e-3): at 1e-3 the learned weights land 3 % from the lab's, here 0.04 %.
name: two_link
duration: 60.0
plant:
  kind: two_link:TwoLinkRobot
  x0: [1.8, 1.6, 0.0, 0.0]
task:
  kind: tracking
  reference: {kind: two_link:Oscillator, amplitude: [0.5, 0.3333333333333333], omega: [2.0, 3.0]}
cost: {Q: [10.0, 10.0, 2.0, 2.0], R: 1.0}
basis: {kind: two_link:Basis23}
critic: {law: normalized_ls, W0: 10.0, Gamma0: 2000.0, eta_c: 1.25, beta: 0.001, nu: 0.005}
actor: {law: modified, W0: 6.0, eta_a1: 5.0, eta_a2: 0.001, eta_a: 0.0}
probing: {kind: two_link:LabProbing, until: 30.0}
solver: {method: dopri5, rtol: 1.0e-6, atol: 1.0e-8}
logging: {every: 0.05}
