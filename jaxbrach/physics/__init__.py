"""Layer 1: the robot (links, friction, an optional tail), its equations of motion and impact
map, the bodies that evaluate them behind one interface, the worlds it climbs (a sloped member, a
ladder) and the RK4 integrator with its dense output."""
