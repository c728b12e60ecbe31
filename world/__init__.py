"""The world: exact unicycle kinematics (:mod:`world.kinematics`), the emulated radio
(:mod:`world.links`) and the world process (:mod:`world.node`)."""
