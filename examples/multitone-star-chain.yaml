# Eight drones follow a two-tone weaving path over a star-plus-chain graph (YAML format).
#
# Leader: x = 4 sin(0.2 t) + 1.5 sin(0.6 t + 1), y = t, z = 10 + 2 cos(0.2 t).
# Two distinct frequencies and a ramp: minimal polynomial s^2 (s^2 + 0.04) (s^2 + 0.36),
# phi = 6, so each drone sends 9 numbers per message and must first learn the six
# coefficients alpha_0 from zero.
# Graph: drone 1 hears the leader and tells drones 2..5 (a star); drone 5 starts a chain
# 5 -> 6 -> 7 -> 8.

name: multi-tone, star + chain

simulation:
  duration: 50.0
  sample_interval: 0.1
  rtol: 1.0e-6
  atol: 1.0e-8

leader:
  name: two tones and a ramp
  polynomial:
    y: [0.0, 1.0]
    z: [10.0]
  sinusoids:
    - {axis: x, amplitude: 4.0, omega: 0.2}
    - {axis: x, amplitude: 1.5, omega: 0.6, phase: 1.0}
    - {axis: z, amplitude: 2.0, omega: 0.2, phase: 1.5707963267948966}  # 2 cos(0.2 t)

graph:
  generator:
    - {kind: star, hub: 1, nodes: [1, 2, 3, 4, 5]}
    - {kind: chain, nodes: [5, 6, 7, 8]}
  leader_to: [1]

formation:
  shape: wedge
  spacing: 4.0
  drop: 0.5

drones:
  count: 8
  E_nom: -1.5
  Gamma_nom: 1.0
  dE: [0.1, -0.1, 0.2, -0.2, 0.3, -0.3, 0.4, -0.4]
  dGamma: 0.2
  p_init: {shape: line, spacing: 5.0, centre: [0.0, -20.0, 8.0]}
  v_init: [0.0, 0.0, 0.0]

gains:
  mu_alpha: 1.0
  mu_zeta: 5.0
  kappa: 1.0
