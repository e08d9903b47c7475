"""The FarmBot link: both sides of the Arduino / Farmduino firmware 6.6.x serial protocol."""
