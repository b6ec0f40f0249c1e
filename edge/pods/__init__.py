"""The IMU pods: wire protocol, transports (HID, serial, I2C, simulator), pod manager."""
