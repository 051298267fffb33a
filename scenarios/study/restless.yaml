# A restless patient: 3 mm of drift, 2 deg of rotation and a 3 mm twitch about
# every 15 s.
description: patient motion, drift and twitches
preset: femoral_leg_3
target: femoral_artery
motion: { drift: 3 mm, drift_rotation: 2 deg, drift_period: 15 s, twitch_every: 15 s, twitch: 3 mm }
