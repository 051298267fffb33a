# A stiff, muscular thigh: 2500 N/m.
description: stiff tissue, 2500 N/m
preset: femoral_leg_4
target: femoral_artery
contact: { stiffness: 2500 N/m }
