# The population of femoral legs for `sonotree campaign` (issue 11): each
# patient is one of seed 002's seven volunteer thighs (the tissue, arm and
# probe of that preset) with its own artery, vein, profunda, femur, skin,
# tissue, flow, imaging and motion drawn from the distributions below, and
# 10 % of the patients get one injected fault.
#
#   sonotree campaign procedures/femoral_doppler_scan.yaml \
#     --population scenarios/populations/femoral.yaml --runs 500 --jobs 2 --seed 1
#
# A factor is a constant (`12 mm`), { uniform: [lo, hi] }, { log_uniform:
# [lo, hi] } or { choice: { a: weight, b: weight } } (or a list, equal
# weights); a rate is a fraction. Leave a factor out and the patient keeps
# the default of the campaign module (src/campaign/population.rs). Patient i
# of seed S draws each factor from its own generator seeded by (S, i, the
# factor's name): the same seed gives the same patients, on any shard.
population: femoral
description: adult superficial femoral arteries, 20 cm scans from the groin down

factors:
  preset: { choice: [femoral_leg_1, femoral_leg_2, femoral_leg_3, femoral_leg_4, femoral_leg_5, femoral_leg_6, femoral_leg_7] }
  # No tracker here: a population describes patients, and every run uses
  # the procedure's own method (the shipped fused tracker). A campaign of
  # the paper's method is `--set tracker=doppler` (or template); a factor
  # `tracker: { choice: { fused: 3, doppler: 1 } }` would mix methods and
  # the summary then gives each one's rate.
  # the artery: depth below the skin at the groin, and how much deeper it
  # is 22 cm down the leg (seed 002's volunteers: 15-30 mm, diving 0-7 mm)
  artery_depth: { uniform: [10 mm, 36 mm] }
  depth_change: { uniform: [-4 mm, 8 mm] }
  artery_radius: { uniform: [2.4 mm, 4.6 mm] }
  # the course: gentle (0.6 periods of lateral sway over the leg), S-shaped
  # (one period), tortuous (two periods: a bend every 5 cm)
  path: { choice: { gentle: 7, s_shaped: 2, tortuous: 1 } }
  sway: { uniform: [2 mm, 10 mm] }
  sway_phase: { uniform: [0, 6.283] }       # rad, where along the leg the sway starts
  profunda: 80 %                            # the profunda femoris branching off at the start
  # the skin: a cylindrical thigh of this radius, or (rarely) flat
  skin: { choice: { cylinder: 9, plane: 1 } }
  thigh_radius: { uniform: [60 mm, 125 mm] }
  fat: { uniform: [2 mm, 14 mm] }
  stiffness: { log_uniform: [400 N/m, 2500 N/m] }   # the contact's, soft to muscular
  noise_grey: { uniform: [3, 18] }                   # electronic noise, grey levels
  attenuation_db_per_cm: { uniform: [0.4, 1.2] }
  peak_velocity: { uniform: [250 mm/s, 1000 mm/s] }  # systolic peak in the artery
  heart_rate: { uniform: [0.75 Hz, 1.6 Hz] }         # 45 to 96 beats per minute
  # patient motion: a slow drift, and in some patients twitches
  drift: { uniform: [0 mm, 3 mm] }
  twitch_rate: 15 %
  twitch: { uniform: [1 mm, 3 mm] }
  twitch_every: { uniform: [10 s, 30 s] }

# lesions of the artery, `at` along it from the groin end (the scan starts
# 10 mm down and covers the procedure's scan_length)
stenosis:
  rate: 12 %
  degree: { uniform: [30 %, 85 %] }
  at: { uniform: [30 mm, 200 mm] }
  length: { uniform: [10 mm, 30 mm] }
occlusion:
  rate: 4 %
  degree: { uniform: [90 %, 99 %] }
  at: { uniform: [30 mm, 200 mm] }
  length: { uniform: [20 mm, 50 mm] }

# injected faults, as in scenarios/femoral_*.yaml: a fault run starts its
# fault at `at` (simulated time; the scan starts about 7 s in)
faults:
  rate: 10 %
  at: { uniform: [5 s, 35 s] }
  kinds:
    force_spike: { weight: 1, force: { uniform: [15 N, 30 N] }, duration: { uniform: [100 ms, 300 ms] } }
    drop_frames: { weight: 1, periods: { uniform: [10, 60] } }
    nan: { weight: 1, device: force, duration: { uniform: [200 ms, 800 ms] } }
    silent: { weight: 1, device: { choice: [arm, probe, force] }, forever: 50 %, duration: { uniform: [0.5 s, 3 s] } }
    probe_lifted: { weight: 1, height: { uniform: [5 mm, 15 mm] }, duration: { uniform: [0.5 s, 2 s] } }
