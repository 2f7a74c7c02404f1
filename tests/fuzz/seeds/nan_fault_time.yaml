faults:
  camera_black: {t_s: .nan}
