# The stereo camera gives nothing: there is no surface to plan on.
scenario: marking_camera_silent
preset: liver_tumor_peak
faults:
  - at: 0 s
    silent: { device: camera, duration: forever }
