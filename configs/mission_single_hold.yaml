# One vehicle, end action hold, the image-detector path (renderer frames + OpenCV colour detector).
vehicles:
  - {url: "udpin://127.0.0.1:14540", system_id: 1, name: alpha}
altitude_m: 40.0
end_action: hold
failsafe:
  target_lost_action: hold
detection:
  source: image
  detector: colour          # or "my_package.my_module:MyDetector" (ImageDetector protocol)
  hsv_low: [170, 120, 100]
  hsv_high: [10, 255, 255]
