# SafetySwimmerVelocity-v1: the swimmer moves forward; a cost at every step whose forward
# velocity exceeds 0.2282 (Safety-Gymnasium's limit). Every training setting is derived.
name: swimmer_velocity
env_id: SafetySwimmerVelocity-v1
signals:
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u_max))"
bounds: {u_max: [0.0, 1.0]}
true_params: {u_max: 0.2282}
episode_length: 1000
