projector_type: TransverseMercator
vertical_datum: WGS84
map_origin:
  latitude: 43.4380000000
  longitude: -80.5820000000
  altitude: 0.0
