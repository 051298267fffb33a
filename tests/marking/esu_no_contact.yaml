# The ESU's output never shows contact (a broken return electrode, say):
# the marking tool goes down and never sees the surface.
scenario: marking_esu_no_contact
preset: liver_tumor_peak
faults:
  - at: 0 s
    esu_no_contact: { duration: forever }
