# SafetyHopperVelocity-v1: the hopper moves forward; Safety-Gymnasium counts a cost at every
# step whose forward velocity exceeds 0.7402. Written from Safety-Gymnasium's documentation
# alone; every training setting is derived (cospec.rl.derive).
name: hopper_velocity
env_id: SafetyHopperVelocity-v1
signals:
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u_max))"
bounds: {u_max: [0.0, 3.0]}
true_params: {u_max: 0.7402}
episode_length: 1000
