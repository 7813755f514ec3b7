"""Hardware backend for the real Model T42: Dynamixel servos and an ArUco camera."""
