"""The world: exact unicycle kinematics (:mod:`world.kinematics`), the emulated radio
(:mod:`fleet.core.geometry`) and the world process (:mod:`world.node`)."""
