# CCM No Force: force zeroed in representation learning and downstream (encode zeroes it too);
# nothing to reconstruct for force, and z' drops rgb or depth only.
defaults:
  - ccm
  - _self_
name: ccm_no_force
zero_force: true
drop_choices: [rgb, depth]
weights: {force: 0.0}
