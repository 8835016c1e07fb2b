# A large wing box: the paper's upper end (height about 90 cm, 3 m between its walls), entered
# through the same 45 x 23 cm porthole. SI units, metres; keys ending in _deg are degrees.
# Frame and conventions: small_wing.yaml and docs/wing_box.md.
name: large_wing
box: {length: 3.0, depth: 2.0, height: 0.9}
porthole:
  width: 0.45
  height: 0.23
  center: [1.0, 0.45]    # mid-height in the rib, 1 m from the right spar
  wall_thickness: 0.012
base: {from_porthole: [-0.05, 0.0, 0.0], heading_deg: 0.0}
obstacles:
  - name: right lower spar cap
    min: [0.0, 0.0, 0.0]
    max: [3.0, 0.08, 0.05]
  - name: right upper spar cap
    min: [0.0, 0.0, 0.85]
    max: [3.0, 0.08, 0.9]
  - name: left lower spar cap
    min: [0.0, 1.92, 0.0]
    max: [3.0, 2.0, 0.05]
  - name: left upper spar cap
    min: [0.0, 1.92, 0.85]
    max: [3.0, 2.0, 0.9]
  - name: rib post                 # a vertical stiffener in the middle of the bay, full height
    min: [1.4, 1.2, 0.0]
    max: [1.5, 1.3, 0.9]
  - name: hydraulic line           # along the right spar at the arm's height
    min: [0.0, 0.08, 0.40]
    max: [3.0, 0.12, 0.44]
