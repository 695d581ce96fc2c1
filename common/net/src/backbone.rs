//! Frozen-backbone RGB features for the cache: a ResNet18 without its classifier (512-d
//! after global pooling, as the paper's frozen RGB encoder), with weights from a file the
//! user supplies (ImageNet weights cannot be downloaded here). The backbone is frozen, so its
//! features are a function of the pose and are computed once, at cache build time.
//!
//! Weight files: safetensors, a libtorch `.ot` archive, or a PyTorch pickle (`.pt`, `.bin`)
//! with torchvision's `resnet18` parameter names (the classifier `fc.*` is not needed);
//! `scripts/export_resnet18.py` writes one from torchvision.

use std::path::{Path, PathBuf};
use tch::{nn, nn::ModuleT, Device, Kind, Tensor};

/// Feature dimension of the ResNet18 backbone.
pub const FEATURE_DIM: usize = 512;

#[derive(Debug, thiserror::Error)]
pub enum BackboneError {
    #[error("{file}: cannot load ResNet18 backbone weights: {message}")]
    Load { file: PathBuf, message: String },
    #[error("backbone input: {0}")]
    Input(String),
    #[error("backbone forward pass: {0}")]
    Forward(String),
}

pub struct Backbone {
    vs: nn::VarStore,
    net: nn::FuncT<'static>,
    pub source: PathBuf,
}

impl Backbone {
    /// Loads a ResNet18 backbone from `path` onto the CPU.
    pub fn load(path: &Path) -> Result<Backbone, BackboneError> {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let net = tch::vision::resnet::resnet18_no_final_layer(&vs.root());
        vs.load(path).map_err(|e| BackboneError::Load { file: path.to_path_buf(), message: e.to_string() })?;
        vs.freeze();
        Ok(Backbone { vs, net, source: path.to_path_buf() })
    }

    /// A backbone with freshly initialised weights (for tests and for writing a weights
    /// file of the expected layout).
    pub fn random(seed: i64) -> Backbone {
        tch::manual_seed(seed);
        let mut vs = nn::VarStore::new(Device::Cpu);
        let net = tch::vision::resnet::resnet18_no_final_layer(&vs.root());
        vs.freeze();
        Backbone { vs, net, source: PathBuf::from("<random>") }
    }

    /// Writes the weights (format by extension, as `load` reads them).
    pub fn save(&self, path: &Path) -> Result<(), BackboneError> {
        self.vs.save(path).map_err(|e| BackboneError::Load { file: path.to_path_buf(), message: e.to_string() })
    }

    /// Features of `n` RGB images (`n * size * size * 3` bytes, row-major HWC), ImageNet-
    /// normalised, `n * 512` floats.
    pub fn features(&self, rgb: &[u8], n: usize, size: usize) -> Result<Vec<f32>, BackboneError> {
        if n == 0 || size < 32 || rgb.len() != n * size * size * 3 {
            return Err(BackboneError::Input(format!("{} bytes for {n} images of {size}x{size} (at least 32 px)", rgb.len())));
        }
        tch::no_grad(|| {
            let x = Tensor::from_slice(rgb).view([n as i64, size as i64, size as i64, 3]).permute([0, 3, 1, 2]).to_kind(Kind::Float);
            let x = tch::vision::imagenet::normalize(&x).map_err(|e| BackboneError::Forward(e.to_string()))?;
            let y = self.net.forward_t(&x, false).flatten(1, -1);
            if y.size() != [n as i64, FEATURE_DIM as i64] {
                return Err(BackboneError::Forward(format!("output of shape {:?}", y.size())));
            }
            Vec::<f32>::try_from(y.flatten(0, -1)).map_err(|e| BackboneError::Forward(e.to_string()))
        })
    }
}

impl essg_sim::cache::FeatureExtractor for Backbone {
    fn dim(&self) -> usize {
        FEATURE_DIM
    }
    fn source(&self) -> String {
        self.source.display().to_string()
    }
    fn features(&self, rgb: &[u8], n: usize, size: usize) -> Result<Vec<f32>, Box<dyn std::error::Error + Send + Sync>> {
        Ok(Backbone::features(self, rgb, n, size)?)
    }
}
