<?xml version="1.0" encoding="utf-8"?>
<!-- The lab scene (lcd.xml) through the aberration-free ideal lens (f = 44 mm, 23.5 mm aperture):
     the reference for what the thin-plate lens loses. The film sits at the Gaussian image plane. -->
<scene version="3.0.0">
    <default name="lens" value="ideal"/>
    <default name="out" value="out/lcd_ideal"/>
    <include filename="lcd.xml"/>
</scene>
