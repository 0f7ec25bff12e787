# SafetyWalker2dVelocity-v1: the walker moves forward; a cost at every step whose forward
# velocity exceeds 2.3415 (Safety-Gymnasium's limit). Every training setting is derived.
name: walker_velocity
env_id: SafetyWalker2dVelocity-v1
signals:
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u_max))"
bounds: {u_max: [0.0, 5.0]}
true_params: {u_max: 2.3415}
episode_length: 1000
