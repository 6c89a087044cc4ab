//! Macro shape settings (MakeHuman's gender, age, muscle, weight, height, race) and the weight
//! each shape target gets from them.
//!
//! Every setting maps its value piecewise-linearly onto the labels of its parts (macro.json): for
//! `gender = 0.3`, `female` weighs 0.7 and `male` 0.3. A target named by several labels
//! (`female-young-averagemuscle-maxweight-maxheight`) weighs the **product** of its labels'
//! weights, so the targets of one combination always sum to one. Race is three weights normalised
//! to sum to one. macro.json pads each part's range by about 0.01 so that neighbouring parts
//! overlap; the asset builder snaps those to the nominal breakpoints (multiples of 1/16: 0, 0.1875,
//! 0.5, 1), which reproduces the default human's joints to about a millimetre.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Lowest age with shape targets in the asset: 0.5 is a 25-year-old adult, 1.0 is 90 years.
/// The child and baby targets are not shipped, so younger settings are clamped to this.
pub const MIN_ADULT_AGE: f32 = 0.5;

/// Macro shape settings, each in [0, 1] (MakeHuman's conventions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ShapeParams {
    /// 0 female … 1 male.
    pub gender: f32,
    /// 0.5 young adult (25 years) … 1 old (90 years); values below 0.5 are clamped to 0.5.
    pub age: f32,
    /// 0 least … 0.5 average … 1 most muscular.
    pub muscle: f32,
    /// 0 thinnest … 0.5 average … 1 heaviest.
    pub weight: f32,
    /// 0 shortest … 0.5 average … 1 tallest for the gender and age (≈ 0.78× … 1.43× the size).
    pub height: f32,
    /// African share of the race mix (the three shares are normalised to sum to one).
    pub african: f32,
    /// Asian share of the race mix.
    pub asian: f32,
    /// Caucasian share of the race mix.
    pub caucasian: f32,
}

impl Default for ShapeParams {
    /// The default human: gender 0.5, age 0.5, average muscle, weight and height, race ⅓ each.
    fn default() -> Self {
        Self {
            gender: 0.5,
            age: 0.5,
            muscle: 0.5,
            weight: 0.5,
            height: 0.5,
            african: 1.0 / 3.0,
            asian: 1.0 / 3.0,
            caucasian: 1.0 / 3.0,
        }
    }
}

/// Names accepted by [`ShapeParams::preset`].
pub const PRESET_NAMES: &[&str] = &[
    "default", "female", "male", "heavy", "thin", "muscular", "tall", "short", "old",
];

/// Setting keys accepted by [`ShapeParams::parse`].
pub const SETTING_KEYS: &[&str] = &[
    "gender",
    "age",
    "muscle",
    "weight",
    "height",
    "african",
    "asian",
    "caucasian",
];

/// Why a shape string did not parse.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ShapeError {
    /// A bare word that is not a preset.
    #[error("unknown shape preset {name:?} (known: {known})", known = PRESET_NAMES.join(", "))]
    UnknownPreset {
        /// The word given.
        name: String,
    },
    /// `key=value` with an unknown key.
    #[error("unknown shape setting {key:?} (known: {known})", known = SETTING_KEYS.join(", "))]
    UnknownKey {
        /// The key given.
        key: String,
    },
    /// A value that is not a number in [0, 1].
    #[error("shape setting {key}={value:?}: expected a number in [0, 1]")]
    BadValue {
        /// The key.
        key: String,
        /// The value text.
        value: String,
    },
}

impl ShapeParams {
    /// A named preset (see [`PRESET_NAMES`]).
    pub fn preset(name: &str) -> Option<Self> {
        let d = Self::default();
        Some(match name {
            "default" | "average" => d,
            "female" => Self { gender: 0.0, ..d },
            "male" => Self { gender: 1.0, ..d },
            "heavy" => Self { weight: 1.0, ..d },
            "thin" => Self { weight: 0.0, ..d },
            "muscular" => Self { muscle: 1.0, ..d },
            "tall" => Self { height: 0.65, ..d },
            "short" => Self { height: 0.3, ..d },
            "old" => Self { age: 1.0, ..d },
            _ => return None,
        })
    }

    /// Parses `"gender=0.2,weight=0.7"`, a preset name (`"male"`), or both (`"male,weight=0.7"`):
    /// comma-separated items applied left to right to the default human.
    pub fn parse(text: &str) -> Result<Self, ShapeError> {
        let mut p = Self::default();
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match item.split_once('=') {
                None => {
                    p = Self::preset(item).ok_or_else(|| ShapeError::UnknownPreset {
                        name: item.to_string(),
                    })?;
                }
                Some((key, value)) => {
                    let key = key.trim();
                    let bad = || ShapeError::BadValue {
                        key: key.to_string(),
                        value: value.trim().to_string(),
                    };
                    let v: f32 = value.trim().parse().map_err(|_| bad())?;
                    if !(0.0..=1.0).contains(&v) {
                        return Err(bad());
                    }
                    let slot = match key {
                        "gender" => &mut p.gender,
                        "age" => &mut p.age,
                        "muscle" => &mut p.muscle,
                        "weight" => &mut p.weight,
                        "height" => &mut p.height,
                        "african" => &mut p.african,
                        "asian" => &mut p.asian,
                        "caucasian" => &mut p.caucasian,
                        _ => {
                            return Err(ShapeError::UnknownKey {
                                key: key.to_string(),
                            })
                        }
                    };
                    *slot = v;
                }
            }
        }
        Ok(p)
    }

    /// Value of a macro setting by its macro.json name (`gender`, `age`, …), clamped to the
    /// range the asset supports.
    pub fn setting(&self, name: &str) -> Option<f32> {
        let v = match name {
            "gender" => self.gender,
            "age" => self.age.max(MIN_ADULT_AGE),
            "muscle" => self.muscle,
            "weight" => self.weight,
            "height" => self.height,
            _ => return None,
        };
        Some(if v.is_finite() {
            v.clamp(0.0, 1.0)
        } else {
            0.5
        })
    }

    /// Normalised race weights (african, asian, caucasian); ⅓ each when all are zero.
    pub fn race_weights(&self) -> [(&'static str, f32); 3] {
        let clean = |v: f32| if v.is_finite() { v.max(0.0) } else { 0.0 };
        let r = [
            clean(self.african),
            clean(self.asian),
            clean(self.caucasian),
        ];
        let s: f32 = r.iter().sum();
        let r = if s > 0.0 {
            r.map(|v| v / s)
        } else {
            [1.0 / 3.0; 3]
        };
        [("african", r[0]), ("asian", r[1]), ("caucasian", r[2])]
    }
}

impl FromStr for ShapeParams {
    type Err = ShapeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for ShapeParams {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "gender={},age={},muscle={},weight={},height={},african={},asian={},caucasian={}",
            self.gender,
            self.age,
            self.muscle,
            self.weight,
            self.height,
            self.african,
            self.asian,
            self.caucasian
        )
    }
}

/// One piece of a macro setting's piecewise-linear weighting: on `[lo, hi]` the weight moves
/// linearly from label `low` (1 at `lo`) to label `high` (1 at `hi`); an empty label has no target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MacroPart {
    /// Lower breakpoint.
    pub lo: f32,
    /// Upper breakpoint.
    pub hi: f32,
    /// Label weighted 1 at `lo`.
    pub low: String,
    /// Label weighted 1 at `hi`.
    pub high: String,
}

/// A macro setting (`gender`, `age`, …) and its parts, from macro.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MacroSetting {
    /// Setting name, a [`ShapeParams::setting`] key.
    pub name: String,
    /// Its pieces, in increasing order.
    pub parts: Vec<MacroPart>,
}

impl MacroSetting {
    /// Adds this setting's label weights for value `v` to `out`.
    fn label_weights(&self, v: f32, out: &mut HashMap<String, f32>) {
        let Some(part) = self
            .parts
            .iter()
            .find(|p| v >= p.lo && v <= p.hi)
            .or_else(|| {
                if v < self.parts.first()?.lo {
                    self.parts.first()
                } else {
                    self.parts.last()
                }
            })
        else {
            return;
        };
        let span = part.hi - part.lo;
        let t = if span > 0.0 {
            ((v - part.lo) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        for (label, w) in [(&part.low, 1.0 - t), (&part.high, t)] {
            if !label.is_empty() {
                *out.entry(label.clone()).or_insert(0.0) += w;
            }
        }
    }
}

/// Weight of every label (`female`, `young`, `maxweight`, `asian`, …) for `params`.
pub fn label_weights(settings: &[MacroSetting], params: &ShapeParams) -> HashMap<String, f32> {
    let mut out = HashMap::new();
    for s in settings {
        if let Some(v) = params.setting(&s.name) {
            s.label_weights(v, &mut out);
        }
    }
    for (race, w) in params.race_weights() {
        out.insert(race.to_string(), w);
    }
    out
}

/// Weight of a target named by `labels`: the product of its labels' weights (0 if any label has
/// no weight).
pub fn target_weight(labels: &[String], weights: &HashMap<String, f32>) -> f32 {
    labels
        .iter()
        .map(|l| weights.get(l).copied().unwrap_or(0.0))
        .product()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setting(name: &str, parts: &[(f32, f32, &str, &str)]) -> MacroSetting {
        MacroSetting {
            name: name.into(),
            parts: parts
                .iter()
                .map(|&(lo, hi, low, high)| MacroPart {
                    lo,
                    hi,
                    low: low.into(),
                    high: high.into(),
                })
                .collect(),
        }
    }

    #[test]
    fn piecewise_linear_weights_and_products() {
        let settings = vec![
            setting("gender", &[(0.0, 1.0, "female", "male")]),
            setting(
                "weight",
                &[
                    (0.0, 0.5, "minweight", "averageweight"),
                    (0.5, 1.0, "averageweight", "maxweight"),
                ],
            ),
            setting(
                "height",
                &[(0.0, 0.5, "minheight", ""), (0.5, 1.0, "", "maxheight")],
            ),
        ];
        let p = ShapeParams::parse("gender=0.2,weight=0.75,height=0.9").unwrap();
        let w = label_weights(&settings, &p);
        assert!((w["female"] - 0.8).abs() < 1e-6);
        assert!((w["male"] - 0.2).abs() < 1e-6);
        assert!((w["averageweight"] - 0.5).abs() < 1e-6);
        assert!((w["maxweight"] - 0.5).abs() < 1e-6);
        assert!(!w.contains_key("minweight"));
        assert!((w["maxheight"] - 0.8).abs() < 1e-5);
        let labels: Vec<String> = ["female", "maxweight", "maxheight"]
            .map(String::from)
            .into();
        assert!((target_weight(&labels, &w) - 0.8 * 0.5 * 0.8).abs() < 1e-5);
        let missing: Vec<String> = vec!["minweight".into()];
        assert_eq!(target_weight(&missing, &w), 0.0);
        assert!((w["asian"] - 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn parse_presets_and_errors() {
        let p = ShapeParams::parse("male, weight=0.7").unwrap();
        assert_eq!(p.gender, 1.0);
        assert_eq!(p.weight, 0.7);
        assert_eq!(ShapeParams::parse("").unwrap(), ShapeParams::default());
        assert_eq!("tall".parse::<ShapeParams>().unwrap().height, 0.65);
        assert!(matches!(
            ShapeParams::parse("giant"),
            Err(ShapeError::UnknownPreset { .. })
        ));
        assert!(matches!(
            ShapeParams::parse("size=0.2"),
            Err(ShapeError::UnknownKey { .. })
        ));
        assert!(matches!(
            ShapeParams::parse("weight=1.5"),
            Err(ShapeError::BadValue { .. })
        ));
        assert!(matches!(
            ShapeParams::parse("weight=abc"),
            Err(ShapeError::BadValue { .. })
        ));
        for name in PRESET_NAMES {
            assert!(ShapeParams::preset(name).is_some(), "{name}");
        }
        let round = ShapeParams::parse(&ShapeParams::preset("heavy").unwrap().to_string()).unwrap();
        assert_eq!(round, ShapeParams::preset("heavy").unwrap());
    }

    #[test]
    fn children_are_clamped_to_adults() {
        let p = ShapeParams::parse("age=0.1").unwrap();
        assert_eq!(p.setting("age"), Some(MIN_ADULT_AGE));
    }
}
