projector_type: TransverseMercator
vertical_datum: WGS84
map_origin:
  latitude: 49.0000000000
  longitude: 8.4000000000
  altitude: 0.0
