# A string-unstable IDM (low acceleration a = 0.3 m/s^2, b = 3 m/s^2): a long speed wave grows car after car
# behind it (tests/test_platoon.py; Treiber & Kesting 2013, ch. 15). For studies of the string behind
# (platoon.driver=string_unstable), never a calibrated driver.
a: 0.3
b: 3.0
