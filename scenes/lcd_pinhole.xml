<?xml version="1.0" encoding="utf-8"?>
<!-- The lab scene (lcd.xml) through a 0.2 mm pinhole 44 mm in front of the film (f/220): about
     15000x less light than the f/1.8 lens, so a low-light capture: 2 s at ISO 6400 (still ~4x
     under the lens' exposure, i.e. shot- and read-noise limited, as the supplement's pinhole). -->
<scene version="3.0.0">
    <default name="lens" value="pinhole"/>
    <default name="exposure" value="2.0"/>
    <default name="iso" value="6400"/>
    <default name="out" value="out/lcd_pinhole"/>
    <include filename="lcd.xml"/>
</scene>
