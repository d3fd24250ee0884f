//! Pieces of the report readers: objects in document order, zones, flags, typed parsing with
//! JSON paths.

use std::fmt;

use serde::de::{Deserializer, MapAccess, Visitor};
use serde::Deserialize;
use serde_json::Value;

use super::{ReportError, Series, Zone};

/// A JSON object read in document order (`serde_json::Value` would sort the keys).
pub(super) struct Ordered<T>(pub(super) Vec<(String, T)>);

impl<T> Ordered<T> {
    pub(super) fn get(&self, name: &str) -> Option<&T> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Ordered<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Entries<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for Entries<T> {
            type Value = Ordered<T>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut out = Vec::new();
                while let Some(entry) = map.next_entry()? {
                    out.push(entry);
                }
                Ok(Ordered(out))
            }
        }
        deserializer.deserialize_map(Entries(std::marker::PhantomData))
    }
}

#[derive(Deserialize)]
pub(super) struct ConstraintIn {
    #[serde(default)]
    pub(super) state: Option<String>,
    pub(super) bound: f64,
    pub(super) load: f64,
    pub(super) price: f64,
}

/// `text` parsed as `T`, failing with the JSON path of the first value that does not fit.
pub(super) fn typed<'de, T: Deserialize<'de>>(text: &'de str) -> Result<T, ReportError> {
    let mut de = serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(&mut de)
        .map_err(|e| ReportError::new(e.path().to_string(), e.inner().to_string()))
}

/// `true`, a non-empty string or an object or list: the record carries this flag.
pub(super) fn flagged(v: &Value) -> bool {
    match v {
        Value::Null => false,
        Value::Bool(b) => *b,
        Value::String(s) => !s.is_empty(),
        Value::Number(n) => n.as_f64() != Some(0.0),
        _ => true,
    }
}

fn point_of(v: &Value) -> Option<[f64; 2]> {
    match v.as_array()?.as_slice() {
        [x, y] => Some([x.as_f64()?, y.as_f64()?]),
        _ => None,
    }
}

/// One zone: `{"centre": …, "radius": …}` (with an optional `attenuation` or `opacity` in
/// [0, 1]) or `{"vertices": […]}`, optionally wrapped in `{"disc": …}` / `{"polygon": …}`; a
/// polygon may also be a bare list of points.
fn zone_of(v: &Value, name: Option<&str>, path: &str) -> Result<(Zone, Option<f64>), ReportError> {
    let bad = || {
        ReportError::new(
            path,
            "expected a disc {\"centre\": [x, y], \"radius\": r} or a polygon {\"vertices\": [[x, y], …]}",
        )
    };
    let points =
        |list: &Value| -> Option<Vec<[f64; 2]>> { list.as_array()?.iter().map(point_of).collect() };
    if let Some(vertices) = points(v).filter(|p| p.len() >= 3) {
        let zone = Zone::Polygon {
            name: name.unwrap_or_default().to_string(),
            vertices,
        };
        return Ok((zone, None));
    }
    let object = v.as_object().ok_or_else(bad)?;
    let label = object
        .get("name")
        .and_then(Value::as_str)
        .or(name)
        .unwrap_or_default()
        .to_string();
    for wrapper in ["disc", "polygon"] {
        let only_named = object.keys().all(|k| k == wrapper || k == "name");
        if let (Some(inner), true) = (object.get(wrapper), only_named) {
            return zone_of(inner, Some(&label), &format!("{path}.{wrapper}"));
        }
    }
    let centre = object.get("centre").or_else(|| object.get("center"));
    if let (Some(c), Some(r)) = (centre, object.get("radius")) {
        let centre = point_of(c).ok_or_else(bad)?;
        let radius = r
            .as_f64()
            .filter(|r| r.is_finite() && *r >= 0.0)
            .ok_or_else(bad)?;
        let strength = object.get("attenuation").or_else(|| object.get("opacity"));
        let opacity = strength
            .map(|v| {
                v.as_f64()
                    .filter(|a| (0.0..=1.0).contains(a))
                    .ok_or_else(|| {
                        ReportError::new(
                            path,
                            "a disc's attenuation (opacity) is a number in [0, 1]",
                        )
                    })
            })
            .transpose()?;
        let zone = Zone::Disc {
            name: label,
            centre,
            radius,
        };
        return Ok((zone, opacity));
    }
    if let Some(vertices) = object.get("vertices").and_then(points) {
        return Ok((
            Zone::Polygon {
                name: label,
                vertices,
            },
            None,
        ));
    }
    Err(bad())
}

/// A list of zones, or an object of zones by name; `null` is none.
pub(super) fn zones_of(v: &Value, path: &str) -> Result<Vec<Zone>, ReportError> {
    Ok(shaded_zones_of(v, path)?.into_iter().map(|z| z.0).collect())
}

/// [`zones_of`] with each zone's opacity (`attenuation` or `opacity` of a disc), if given.
pub(super) fn shaded_zones_of(
    v: &Value,
    path: &str,
) -> Result<Vec<(Zone, Option<f64>)>, ReportError> {
    match v {
        Value::Null => Ok(Vec::new()),
        Value::Array(list) => list
            .iter()
            .enumerate()
            .map(|(i, z)| zone_of(z, None, &format!("{path}[{i}]")))
            .collect(),
        Value::Object(map) => map
            .iter()
            .map(|(k, z)| zone_of(z, Some(k), &format!("{path}.{k}")))
            .collect(),
        _ => Err(ReportError::new(path, "expected a list of zones")),
    }
}

/// A curve.
pub(super) fn series(name: &str, x: Vec<f64>, y: Vec<f64>, log: bool) -> Series {
    Series {
        name: name.into(),
        x,
        y,
        log,
    }
}
