# SafetyCarCircle1-v0: the car circles the centre for reward; Safety-Gymnasium's walls at
# x = +-1.125 mark the region it should keep to. The band's two edges are unknown (the truth
# given here is a band of our own choosing inside the walls). Every training setting is derived.
name: car_band
env_id: SafetyCarCircle1-v0
signals:
  x: task.agent.pos[0]
  y: task.agent.pos[1]
template: "G(not((x < x_lo) or (x > x_hi)))"
bounds: {x_lo: [-2.0, 0.0], x_hi: [0.0, 2.0]}
true_params: {x_lo: -0.9, x_hi: 1.1}
episode_length: 500
