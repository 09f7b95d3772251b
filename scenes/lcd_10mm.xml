<?xml version="1.0" encoding="utf-8"?>
<!-- The lab scene (lcd.xml) through the 10 mm dual-surface design "A" (both aspheres folded),
     Table 1 read literally; film where the PSF peak's scale equals the prototype's calibration. -->
<scene version="3.0.0">
    <default name="lens" value="peng2019_10mm_folded"/>
    <default name="out" value="out/lcd_10mm"/>
    <include filename="lcd.xml"/>
</scene>
