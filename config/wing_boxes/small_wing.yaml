# A small wing box: the paper's lower end (height about 25 cm; boxes are 20-90 cm high and 1-3 m
# long between their walls), entered through the 45 x 23 cm porthole. SI units, metres; keys
# ending in _deg are degrees. Conventions and assumptions: docs/wing_box.md.
#
# Box frame: origin at the inner corner of the porthole wall, the right-hand wall and the lower
# skin; x into the box (normal to the porthole wall), y along the porthole wall (to the left
# seen through the porthole), z up. The inside is x in [0, length], y in [0, depth],
# z in [0, height]; the porthole wall lies at x in [-wall_thickness, 0].
name: small_wing
box: {length: 1.0, depth: 1.1, height: 0.25}
porthole:
  width: 0.45            # along y
  height: 0.23           # along z
  center: [0.55, 0.125]  # (y, z) of the porthole's centre on the wall
  wall_thickness: 0.008  # the rib web the porthole is cut in
# The arm's base: the point where the tilt axis meets the azimuth axis (vertical), given from the
# porthole's centre in box axes. The actuators sit outside, 5 cm behind the wall's inner face.
# heading_deg: the direction of the arm's base x axis (link 1 at tilt 0) at azimuth 0, from +x.
base: {from_porthole: [-0.05, 0.0, 0.0], heading_deg: 0.0}
# Fixed obstacles inside, as boxes in the box frame (min and max corners). Only those that reach
# the height band the arm sweeps (base height +- link half-height + sag) count in the plan view.
obstacles:
  - name: right lower spar cap     # spar caps run along the spars, against the skins
    min: [0.0, 0.0, 0.0]
    max: [1.0, 0.05, 0.03]
  - name: right upper spar cap
    min: [0.0, 0.0, 0.22]
    max: [1.0, 0.05, 0.25]
  - name: left lower spar cap
    min: [0.0, 1.05, 0.0]
    max: [1.0, 1.1, 0.03]
  - name: left upper spar cap
    min: [0.0, 1.05, 0.22]
    max: [1.0, 1.1, 0.25]
  - name: spar stiffener           # a vertical stiffener on the left spar web, full height
    min: [0.42, 1.02, 0.0]
    max: [0.46, 1.1, 0.25]
  - name: fuel pipe                # crosses the bay at mid-height, 35 cm from the far wall
    min: [0.65, 0.0, 0.10]
    max: [0.69, 0.25, 0.15]
